"""The :class:`Assembler`: a time-ordered stream of messages -> model steps.  No rclpy.

The rules are documented in the package docstring (``star_ros/assembler/__init__.py``).
"""
from __future__ import annotations

from collections import Counter, deque
from pathlib import Path
from typing import Any

import numpy as np

from ..taskspec import TaskSpec, field_def, load_task_spec
from .cdr import STAMP as _STAMP
from .matching import Step, StepMatching
from .readers import Skip, TopicReader, stamp_of
from .report import AssemblerReport
from .timebase import MEDIAN_WINDOW, TimeBase

__all__ = ['Assembler', 'MESSAGE_REASONS', 'Step']

MESSAGE_REASONS = ('missing_joint', 'wrong_size', 'non_finite', 'out_of_order', 'zero_stamp',
                   'bad_quaternion', 'bad_message', 'stamp_jump')


def _bound(deserialize, topic):
    return lambda raw: deserialize(topic, raw)


class Assembler(TimeBase, StepMatching, AssemblerReport):
    """Turns a time-ordered stream of ``(topic, stamp_ns, msg)`` into :class:`Step` s.

    ``push(topic, stamp_ns, msg)`` returns the steps completed by this message (usually 0 or 1).
    ``stamp_ns`` is the receive / bag log time: it stamps the topics declared
    ``stamp: arrival``; every other message is stamped by its header.  Unknown topics are
    ignored.  ``msg`` may also be the message serialized (``bytes``, from an rclpy raw
    subscription): the topics in :attr:`raw_topics` are read from the bytes in place, any
    other serialized message is first deserialized with ``deserialize(topic, raw)``; the
    steps are those of the deserialized messages.

    Split by concern into mixins (their methods are the Assembler's own, no extra call
    frames): :class:`~.timebase.TimeBase` (stray stamps, episodes, missed steps),
    :class:`~.matching.StepMatching` (matching, assembly, set-point actions),
    :class:`~.report.AssemblerReport` (``stats``, ``hints``); this module keeps the state and
    the input path (``push``, ``flush``, ``expire``).
    """

    def __init__(self, spec: TaskSpec | str | Path | dict, *, max_pending: int = 8,
                 buffer_len: int = 2048, max_quarantine: int = 64, deserialize=None):
        spec = load_task_spec(spec)
        spec.require_complete()
        self.spec = spec
        self.trigger = spec.trigger
        self.period_ns = None if spec.period is None else int(round(spec.period * 1e9))
        self.tol_ns = int(round(spec.tolerance * 1e9))
        self.gap_ns = int(round(spec.episode_gap * 1e9))
        self.max_pending = max_pending
        self.buffer_len = buffer_len
        self.max_quarantine = max_quarantine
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
        # A step's values come as the trigger's then each buffered topic's, in channel order;
        # `_order` puts them into [state, action] order (None: they are in it already).
        order = [i for t in [self.trigger, *self._buffered] if t is not None
                 for i, c in enumerate(chans) if c.topic == t]
        self._order = (None if order == list(range(len(chans)))
                       else np.argsort(np.array(order, dtype=np.intp)))
        self._unwrap = np.array([i for i, c in enumerate(spec.state) if c.unwrap], dtype=np.intp)
        self._sp = np.array([i for i, c in enumerate(spec.action) if c.setpoint], dtype=np.intp)
        self._has_unwrap, self._has_sp = bool(self._unwrap.size), bool(self._sp.size)
        self._sp_angle = np.array([field_def(spec.topics[c.topic], c.field).kind == 'angle'
                                   for c in spec.action if c.setpoint], dtype=bool)
        self.skipped: Counter = Counter()             # message reason -> count
        self.skipped_by_topic: Counter = Counter()    # (topic, reason) -> count
        self.dropped_steps: Counter = Counter()       # step reason ('no_match:<topic>', ...) -> count
        self.received: Counter = Counter()            # topic -> valid messages
        self.missed_steps = 0                         # steps detected missing from stamp gaps
        self.steps_out = 0
        self.resets = 0
        self.last_detail: dict[str, str] = {}         # reason -> last detail text
        self.first_detail: dict[str, str] = {}        # reason -> first detail text
        self.episode = -1
        self._intervals: deque = deque(maxlen=MEDIAN_WINDOW)
        self._n_intervals = 0
        self.step_ns: int | None = self.period_ns     # the reference step (period or median)
        self._full_reset()

    # -- state ---------------------------------------------------------------------------
    def _full_reset(self) -> None:
        self._buffers = {t: deque(maxlen=self.buffer_len) for t in self._buffered}
        self._last_stamp: dict[str, int] = {}
        self._pending: deque = deque()   # [stamp, trigger_values, episode, index, valid, brk]
        self._last_step_stamp: int | None = None     # last trigger / grid time
        self._index = -1
        self._next_grid: int | None = None
        self._last_any: int | None = None
        self._base: int | None = None                # newest accepted stamp of any topic
        self._quarantine: list = []                  # (topic, stamp, msg): far from _base
        self._q_base: int | None = None              # _base when the quarantine began
        self._break = True                           # next emitted step starts a segment
        self._prev_state: np.ndarray | None = None
        self._last_emitted_episode = None
        self._held: Step | None = None               # set-point actions: waits for step t+1
        self._held_sp: np.ndarray | None = None

    def reset(self) -> None:
        """Forget everything buffered; the next step starts a new episode."""
        self._full_reset()
        self.resets += 1

    def _count(self, topic: str, reason: str, detail: str = '') -> None:
        self.skipped[reason] += 1
        self.skipped_by_topic[(topic, reason)] += 1
        if detail:
            self.last_detail[reason] = f'{topic}: {detail}'
            self.first_detail.setdefault(reason, self.last_detail[reason])

    # -- input ---------------------------------------------------------------------------
    def push(self, topic: str, stamp_ns: int, msg: Any) -> list[Step]:
        reader = self._readers.get(topic)
        if reader is None:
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
        if self._base is not None and abs(st - self._base) > self.gap_ns:
            self._hold_back(topic, st, msg, out)
        else:
            self._accept(topic, st, msg, out)
            if self._pending:
                self._resolve(out, force=False)
        return out

    def _accept(self, topic: str, st: int, msg, out: list) -> None:
        if self._quarantine and st > self._q_base:
            self._reject_quarantine()
        last = self._last_stamp.get(topic)
        if last is not None and st <= last:
            self._count(topic, 'out_of_order', f'{st} after {last}')
            return
        self._last_stamp[topic] = st
        if self._base is None or st > self._base:
            self._base = st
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
                self._buffers[topic].append((st, values))
        else:
            self._advance_grid(st, out)
            if valid and reader.n:
                self._buffers[topic].append((st, values))

    def flush(self) -> list[Step]:
        """Resolve all waiting steps with what has been received (end of a bag)."""
        out: list[Step] = []
        self._resolve(out, force=True, all_=True)
        self._release_held(out)
        return out

    def expire(self, now_ns: int) -> list[Step]:
        """Live end of an episode: once ``now_ns`` (the node clock) is more than episode_gap
        past the newest stamp, nothing can still complete the waiting steps; resolve them
        (and the last set-point step) as ``flush`` does."""
        if self._base is None or now_ns - self._base <= self.gap_ns:
            return []
        if not self._pending and self._held is None:
            return []
        return self.flush()
