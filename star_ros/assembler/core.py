"""The :class:`Assembler`: a time-ordered stream of messages -> model steps.  No rclpy.

The rules are documented in the package docstring (``star_ros/assembler/__init__.py``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ..taskspec import TaskSpec, load_task_spec
from .cdr import STAMP as _STAMP
from .matching import Matcher, Step, StepBuilder
from .frames import FrameChecks
from .readers import Skip, TopicReader, stamp_of
from .report import MESSAGE_REASONS, Counts, assembler_hints, assembler_stats
from .timebase import TimeBase

__all__ = ['Assembler', 'MESSAGE_REASONS', 'Step']


def _bound(deserialize, topic):
    return lambda raw: deserialize(topic, raw)


class Assembler:
    """Turns a time-ordered stream of ``(topic, stamp_ns, msg)`` into :class:`Step` s.

    ``push(topic, stamp_ns, msg)`` returns the steps completed by this message (usually 0 or 1).
    ``stamp_ns`` is the receive / bag log time: it stamps the topics declared
    ``stamp: arrival``; every other message is stamped by its header.  Unknown topics are
    ignored.  ``msg`` may also be the message serialized (``bytes``, from an rclpy raw
    subscription): the topics in :attr:`raw_topics` are read from the bytes in place, any
    other serialized message is first deserialized with ``deserialize(topic, raw)``; the
    steps are those of the deserialized messages.

    The Assembler owns, by composition: its readers (message -> values), its
    :class:`~.timebase.TimeBase` (``time``: stray stamps, episodes, missed steps), its
    :class:`~.matching.Matcher` (``matcher``: buffers, pending steps) and its
    :class:`~.matching.StepBuilder` (``builder``: values -> steps, set-point actions); the
    counters and their words are in ``report``.  One message's path is :meth:`push` ->
    :meth:`_accept` -> :meth:`_new_trigger` / :meth:`_advance_grid` -> :meth:`_resolve`.
    """

    def __init__(self, spec: TaskSpec | str | Path | dict, *, max_pending: int = 8,
                 buffer_len: int = 2048, max_quarantine: int = 64, deserialize=None,
                 episode_markers: bool = False):
        spec = load_task_spec(spec)
        spec.require_complete()
        self.spec = spec
        self.trigger = spec.trigger
        self.period_ns = None if spec.period is None else int(round(spec.period * 1e9))
        self.tol_ns = int(round(spec.tolerance * 1e9))
        self.gap_ns = int(round(spec.episode_gap * 1e9))
        self.max_pending = max_pending
        self.n_state, self.n_action = spec.n_state, spec.n_action
        self._arrival = spec.arrival_topics
        chans = [*spec.state, *spec.action]
        self._readers: dict[str, TopicReader] = {}
        for topic, msgtype in spec.topics.items():
            cs = [c for c in chans if c.topic == topic]
            self._readers[topic] = TopicReader(
                topic, msgtype, cs, spec.projections,
                None if deserialize is None else _bound(deserialize, topic))
        # topics whose serialized messages are read in place (a raw subscription pays off)
        self.raw_topics = frozenset(t for t, r in self._readers.items() if r.reads_raw)
        self._buffered = [t for t in spec.topics if t != self.trigger and self._readers[t].n]
        self.counts = Counts()
        self.skipped = self.counts.skipped                    # message reason -> count
        self.skipped_by_topic = self.counts.skipped_by_topic  # (topic, reason) -> count
        self.dropped_steps = self.counts.dropped_steps        # step reason -> count
        self.received = self.counts.received                  # topic -> valid messages
        self.last_detail = self.counts.last_detail            # reason -> last detail text
        self._count = self.counts.count
        self.resets = 0
        self.time = TimeBase(gap_ns=self.gap_ns, tol_ns=self.tol_ns, period_ns=self.period_ns,
                             single_topic=len(self._readers) == 1, trigger=self.trigger,
                             max_quarantine=max_quarantine, count=self._count)
        self.time.markers = bool(episode_markers)
        self.lost_messages = self.counts.lost_messages      # topic -> reported lost
        self.sequence_gaps = self.counts.sequence_gaps      # topic -> missing by sequence
        self.matcher = Matcher(self._buffered, self.trigger, self.tol_ns, buffer_len)
        self.builder = StepBuilder.for_spec(spec, self._buffered, self.dropped_steps)
        self.frames = FrameChecks(spec, self._count)
        self._frame_topics = frozenset(spec.frames)
        self._marker = spec.episode_marker[0] if spec.episode_marker else None
        self.episode_markers = 0                      # episode-marker messages received
        self.first_detail = self.counts.first_detail          # reason -> first detail text

    # -- what others read ----------------------------------------------------------------
    @property
    def episode(self) -> int:
        """The current episode (-1 before the first step)."""
        return self.time.episode

    @property
    def missed_steps(self) -> int:
        """Steps detected missing from stamp gaps."""
        return self.time.missed_steps

    @property
    def step_ns(self) -> int | None:
        """The reference step: the period, or the running median trigger interval."""
        return self.time.step_ns

    @property
    def steps_out(self) -> int:
        return self.builder.steps_out

    @property
    def trigger_frame(self) -> str | None:
        """The frame_id of the first trigger message (None: none yet, or header-less)."""
        return self.frames.trigger_frame

    @property
    def frame_mismatches(self):
        """topic -> messages in another frame than the spec declares."""
        return self.frames.mismatches

    @property
    def loss_gaps(self) -> int:
        """Gaps longer than episode_gap taken as losses (their steps are in missed_steps)."""
        return self.time.loss_gaps

    @property
    def jumps_back(self) -> int:
        """Times the stamps went back (a clock stepped back, a bag played again)."""
        return self.time.jumps_back

    # -- what the middleware and the caller know -----------------------------------------
    def note_lost(self, topic: str, count: int = 1) -> None:
        """``count`` messages on ``topic`` were reported lost by the middleware (rclpy's
        ``message_lost`` event): counted in ``lost_messages``; a gap longer than
        episode_gap before the next step is then a loss, not an episode boundary."""
        if count > 0:
            self.lost_messages[topic] += int(count)
            self.time.note_lost()

    def note_sequence_gap(self, topic: str, count: int) -> None:
        """``count`` messages on ``topic`` are missing by their publisher's sequence numbers
        (DDS publication sequence numbers, or a counter in the message): counted in
        ``sequence_gaps``; like :meth:`note_lost`, a long gap before the next step is a
        loss."""
        if count > 0:
            self.sequence_gaps[topic] += int(count)
            self.time.note_lost()

    def mark_episode(self, stamp_ns: int) -> None:
        """An explicit episode marker (e.g. a message on an episode-marker topic): the first
        step stamped at or after ``stamp_ns`` opens a new episode (what still waits is
        resolved first, as at a gap), and from now on gaps alone never open one (they are
        counted as losses)."""
        self.time.mark_episode(stamp_ns)

    def stats(self) -> dict:
        return assembler_stats(self)

    def hints(self) -> list[str]:
        """Likely misconfigurations, in words (for diagnostics and error messages)."""
        return assembler_hints(self)

    def reset(self) -> None:
        """Forget everything buffered; the next step starts a new episode."""
        self._full_reset()
        self.resets += 1

    def _full_reset(self) -> None:
        self.matcher.clear()
        self.time.restart()
        self.builder.clear()

    # -- input ---------------------------------------------------------------------------
    def push(self, topic: str, stamp_ns: int, msg: Any) -> list[Step]:
        reader = self._readers.get(topic)
        if reader is None:
            if topic == self._marker:
                return self._episode_marker(stamp_ns, msg)
            return []
        raw = msg.__class__ is bytes
        if raw and not reader.reads_in_place(msg):
            try:
                msg, raw = reader.deserialized(msg), False
            except Skip as skip:
                self._count(topic, skip.reason, skip.detail)
                return []
        if topic in self._arrival:
            st = int(stamp_ns)
        elif raw:                       # read in place: little-endian CDR, header first
            sec, nanosec = _STAMP(msg, 4)
            st = sec * 1_000_000_000 + nanosec
        else:
            try:
                st = stamp_of(msg)
            except (AttributeError, TypeError, ValueError):
                self._count(topic, 'bad_message', 'no header stamp')
                return []
            if st is None:
                st = int(stamp_ns)
        if st == 0:
            self._count(topic, 'zero_stamp')
            return []
        if st < 0:
            self._count(topic, 'stamp_jump', f'negative stamp {st}')
            return []
        out: list[Step] = []
        if (topic in self._frame_topics or not self.frames.trigger_known) and \
                not self.frames.accept(topic, msg):
            return []
        if self.time.is_stray(st):
            self._hold_back(topic, st, msg, out)
        else:
            self._accept(topic, st, msg, out)
            if self.matcher.pending:
                self._resolve(out, force=False)
        return out

    def _hold_back(self, topic: str, st: int, msg, out: list) -> None:
        """A stray stamp waits aside until it is confirmed as a new time base; time going
        back (a bag played again) starts the assembler over."""
        confirmed = self.time.hold_back(topic, st, msg)
        if confirmed is None:
            return
        agree, went_back = confirmed
        if went_back:
            self._finish_all(out)
            self._full_reset()
            self.resets += 1
        for t, s, m in agree:
            self._accept(t, s, m, out)
            self._resolve(out, force=False)

    def _accept(self, topic: str, st: int, msg, out: list) -> None:
        self.time.accepting(st)
        last_stamp = self.matcher.last_stamp
        last = last_stamp.get(topic)
        if last is not None and st <= last:
            self._count(topic, 'out_of_order', f'{st} after {last}')
            if topic == self.trigger or self.period_ns is not None:
                self.time.went_back(st, last)       # the clock stepped back a little
            return
        last_stamp[topic] = st
        self.time.advance(st)
        reader = self._readers[topic]
        try:
            values = reader.values(msg) if reader.n else []
            valid = True
        except Skip as skip:
            self._count(topic, skip.reason, f'{skip.detail} at stamp {st} ns' if skip.detail
                        else '')
            values, valid = None, False
        if valid:
            self.received[topic] += 1
        if self.period_ns is None:
            if topic == self.trigger:
                self._new_trigger(st, values, valid, out)
            elif valid and reader.n:
                self.matcher.buffers[topic].append((st, values))
        else:
            self._advance_grid(st, out)
            if valid and reader.n:
                self.matcher.buffers[topic].append((st, values))

    def _slot(self, t: int, out: list) -> tuple[int, int, bool]:
        """(episode, index, break before) of a new step at t; a new episode first resolves
        what still waits from the previous one."""
        ep, idx, brk, new_episode = self.time.slot(t)
        if new_episode:
            self._finish_all(out)
            self.builder.start_segment()
        return ep, idx, brk

    def _new_trigger(self, t: int, values, valid: bool, out: list) -> None:
        ep, idx, brk = self._slot(t, out)
        pending = self.matcher.pending
        if not self._buffered and not pending:
            # the trigger is the only topic: its step is complete now (what `_resolve`
            # would do with it at once, without the queue; the 1 kHz path)
            self.builder.complete(t, values if valid else None, ep, idx, brk,
                                  None if valid else f'bad_trigger:{self.trigger}', out)
            return
        pending.append([t, values, ep, idx, valid, brk])
        while len(pending) > self.max_pending:
            self._resolve(out, force=True, one=True)

    def _advance_grid(self, st: int, out: list) -> None:
        pending = self.matcher.pending
        for t in self.time.grid_times(st):
            ep, idx, brk = self._slot(t, out)
            pending.append([t, None, ep, idx, True, brk])
            while len(pending) > self.max_pending:
                self._resolve(out, force=True, one=True)

    def _resolve(self, out: list, force: bool, one: bool = False, all_: bool = False) -> None:
        complete = self.builder.complete
        for t, values, ep, idx, brk, reason in self.matcher.resolve(force, one, all_):
            complete(t, values, ep, idx, brk, reason, out)

    def _finish_all(self, out: list) -> None:
        """Resolve every waiting step with what has arrived; release the held one."""
        self._resolve(out, force=True, all_=True)
        self.builder.release_held(out)

    def _episode_marker(self, stamp_ns: int, msg) -> list[Step]:
        """A message on the spec's episode-marker topic ends the current episode now: what
        waits is resolved with what has arrived (the last set-point step released), and the
        first step stamped at or after the marker opens a new episode."""
        try:
            st = stamp_of(msg)
        except (AttributeError, TypeError, ValueError):
            st = None
        out = self.flush()
        self.mark_episode(int(stamp_ns) if not st else st)
        self.episode_markers += 1
        return out

    def flush(self) -> list[Step]:
        """Resolve all waiting steps with what has been received (end of a bag)."""
        out: list[Step] = []
        self._finish_all(out)
        return out

    def expire(self, now_ns: int) -> list[Step]:
        """Live end of an episode: once ``now_ns`` (the node clock) is more than episode_gap
        past the newest stamp, nothing can still complete the waiting steps; resolve them
        (and the last set-point step) as ``flush`` does."""
        base = self.time.base
        if base is None or now_ns - base <= self.gap_ns:
            return []
        if not self.matcher.pending and not self.builder.holding:
            return []
        return self.flush()

