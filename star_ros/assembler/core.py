"""The :class:`Assembler`: a time-ordered stream of messages -> model steps.  No rclpy.

The rules are documented in the package docstring (``star_ros/assembler/__init__.py``).
"""
from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..taskspec import TaskSpec, field_def, load_task_spec
from .cdr import STAMP as _STAMP
from .readers import Skip, TopicReader, stamp_of

__all__ = ['Assembler', 'MESSAGE_REASONS', 'Step']

MESSAGE_REASONS = ('missing_joint', 'wrong_size', 'non_finite', 'out_of_order', 'zero_stamp',
                   'bad_quaternion', 'bad_message', 'stamp_jump')
TWO_PI = 2.0 * math.pi
MEDIAN_WINDOW = 31        # trigger intervals of the running median step
MEDIAN_EVERY = 8          # the median is recomputed every this many intervals
MIN_INTERVALS = 4         # intervals needed before missed steps are detected


@dataclass(slots=True)
class Step:
    """One model step: state ``s_k`` and action ``a_k`` at stamp ``t_k``."""

    stamp_ns: int
    state: np.ndarray          # (n,)
    action: np.ndarray         # (m,)
    new_episode: bool          # True: first step of an episode / segment (reset the filter)
    episode: int = 0           # episode counter (episodes split by `episode_gap`)
    index: int = 0             # index of the step's trigger within its episode
    # False for the last step of a segment when actions are set-point differences: its
    # set-point successor never came, so its set-point actions are 0 (and unused offline)
    action_known: bool = True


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

    def _hold_back(self, topic: str, st: int, msg, out: list) -> None:
        """A stamp more than episode_gap from the newest one: a new time base (an episode
        starts, a bag is played again) only if the trigger and another topic agree on it
        (or, with a single topic, two of its messages); until then it waits aside."""
        q = self._quarantine
        if not q:
            self._q_base = self._base
        q.append((topic, st, msg))
        if len(q) > self.max_quarantine:
            t, s, _ = q.pop(0)
            self._count(t, 'stamp_jump', f'{s} is more than episode_gap from {self._base}')
        agree = [e for e in q if abs(e[1] - st) <= self.gap_ns]
        topics = {e[0] for e in agree}
        if len(self._readers) == 1:
            confirmed = len(agree) >= 2
        else:
            confirmed = len(topics) >= 2 and (self.trigger is None or self.trigger in topics)
        if confirmed:
            self._quarantine = []
            for t, s, _ in q:
                if abs(s - st) > self.gap_ns:
                    self._count(t, 'stamp_jump', f'{s} is far from the new time base {st}')
            if st < self._base:             # time went back (a bag played again): start over
                self._resolve(out, force=True, all_=True)
                self._release_held(out)
                self._full_reset()
                self.resets += 1
            for t, s, m in agree:
                self._accept(t, s, m, out)
                self._resolve(out, force=False)

    def _reject_quarantine(self) -> None:
        """Time moved on at the old base: what waited aside were stray stamps."""
        for t, s, _ in self._quarantine:
            self._count(t, 'stamp_jump', f'{s} is more than episode_gap from {self._q_base}')
        self._quarantine = []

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
            self._count(topic, skip.reason, skip.detail)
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

    def _start_slot(self, t: int, out: list) -> tuple[int, int, bool]:
        """(episode, index, break before this step) of a new step at t."""
        last = self._last_step_stamp
        self._last_step_stamp = t
        if last is None or t - last > self.gap_ns:
            # new episode: resolve what still waits from the previous one first
            self._resolve(out, force=True, all_=True)
            self._release_held(out)
            self.episode += 1
            self._index = 0
            self._break = True
            return self.episode, self._index, False
        missed = self._missed_between(last, t) if self.period_ns is None else 0
        self._index += 1 + missed
        return self.episode, self._index, missed > 0

    def _missed_between(self, last: int, t: int) -> int:
        """Trigger steps missing between two consecutive triggers, against the running median
        trigger interval (counted in ``missed_steps``; the step after them starts a segment).

        A gap enters the median as the intervals it stands for (dt / (missed + 1)): in a burst
        of losses (every other message for half a second) the median must not learn the
        lossy rate and stop counting.  The price: a publisher that really slows down to half
        its rate keeps being reported as missing every other step (WARN), which is what
        someone watching a 1 kHz estimator wants to know anyway."""
        dt = t - last
        n = self._n_intervals + 1
        missed = 0
        if n > MIN_INTERVALS and 2 * dt >= 3 * self.step_ns:
            missed = int(round(dt / self.step_ns)) - 1
            self.missed_steps += missed
        self._intervals.append(dt // (missed + 1))
        self._n_intervals = n
        if n == MIN_INTERVALS or (n > MIN_INTERVALS and n % MEDIAN_EVERY == 0):
            ordered = sorted(self._intervals)     # ~1 us for 31 ints (np.median: ~10 us)
            self.step_ns = ordered[len(ordered) // 2]
        return missed

    def _new_trigger(self, t: int, values, valid: bool, out: list) -> None:
        ep, idx, brk = self._start_slot(t, out)
        if not self._buffered and not self._pending:
            # the trigger is the only topic: its step is complete now (what `_resolve`
            # would do with it at once, without the queue; the 1 kHz path)
            self._complete(t, values if valid else None, ep, idx, brk,
                           None if valid else f'bad_trigger:{self.trigger}', out)
            return
        self._pending.append([t, values, ep, idx, valid, brk])
        while len(self._pending) > self.max_pending:
            self._resolve(out, force=True, one=True)

    def _advance_grid(self, st: int, out: list) -> None:
        P = self.period_ns
        last = self._last_any
        if last is None or st - last > self.gap_ns:
            self._next_grid = -(-st // P) * P
            self._last_step_stamp = None
        elif st > last:
            # grid times with no message of any topic near them were missed
            first = (last + self.tol_ns) // P + 1
            final = -(-(st - self.tol_ns) // P) - 1
            self.missed_steps += max(0, final - first + 1)
        self._last_any = max(st, last or st)
        while self._next_grid <= st:
            t = self._next_grid
            ep, idx, _ = self._start_slot(t, out)
            self._pending.append([t, None, ep, idx, True, False])
            self._next_grid += P
            while len(self._pending) > self.max_pending:
                self._resolve(out, force=True, one=True)

    # -- matching ------------------------------------------------------------------------
    def _match(self, topic: str, t: int, force: bool):
        """('ok', values) | ('wait', None) | ('missing', None) for the step at t."""
        buf = self._buffers[topic]
        tol = self.tol_ns
        best, best_d = None, None
        latest = None
        for s, v in buf:
            latest = s
            d = abs(s - t)
            if d <= tol and (best_d is None or d < best_d):
                best, best_d = v, d
        if latest is not None and latest >= t:
            return ('ok', best) if best is not None else ('missing', None)
        last_seen = self._last_stamp.get(topic)
        if last_seen is not None and last_seen > t + tol:
            return ('ok', best) if best is not None else ('missing', None)
        if force:
            return ('ok', best) if best is not None else ('missing', None)
        return ('wait', None)

    def _resolve(self, out: list, force: bool, one: bool = False, all_: bool = False) -> None:
        first = True
        while self._pending:
            t, tvals, ep, idx, valid, brk = self._pending[0]
            do_force = force and (all_ or first)
            first = False
            values = list(tvals) if tvals else []
            reason = None
            if not valid:
                reason = f'bad_trigger:{self.trigger}'
            else:
                for topic in self._buffered:
                    status, v = self._match(topic, t, do_force)
                    if status == 'wait':
                        return
                    if status == 'missing':
                        reason = f'no_match:{topic}'
                        break
                    values += v
            self._pending.popleft()
            self._prune(t)
            self._complete(t, values, ep, idx, brk, reason, out)
            if one:
                return

    def _complete(self, t, values, ep, idx, brk, reason, out: list) -> None:
        """A resolved step: delivered, or counted in ``dropped_steps`` under ``reason``."""
        if brk:                          # missed steps before this one
            self._segment_end(out)
        if reason is not None:
            self.dropped_steps[reason] += 1
            self._segment_end(out)
        else:
            self._deliver(self._emit(t, values, ep, idx), out)

    def _prune(self, t: int) -> None:
        lim = t - self.tol_ns
        for buf in self._buffers.values():
            # keep the newest entry even if old: it may still be the latest seen
            while len(buf) > 1 and buf[0][0] < lim:
                buf.popleft()

    def _emit(self, t, values, ep, idx) -> Step:
        n = self.n_state
        if self._order is None:     # two fresh arrays: two numpy calls rather than three
            state = np.array(values[:n], dtype=float)
            action = np.array(values[n:], dtype=float)
        else:
            vec = np.array(values, dtype=float)[self._order]
            state, action = vec[:n], vec[n:]      # views of a fresh array: not shared
        new = self._break or self._last_emitted_episode != ep
        if self._has_unwrap:
            if not new and self._prev_state is not None:
                u = self._unwrap
                prev = self._prev_state[u]
                state[u] = state[u] + TWO_PI * np.round((prev - state[u]) / TWO_PI)
            self._prev_state = state.copy()
        self._break = False
        self._last_emitted_episode = ep
        return Step(t, state, action, new, ep, idx)

    # -- set-point actions: step t goes out when step t+1 gives its action -----------------
    def _segment_end(self, out: list) -> None:
        self._break = True
        self._release_held(out)

    def _deliver(self, step: Step, out: list) -> None:
        if not self._has_sp:
            self.steps_out += 1
            out.append(step)
            return
        held = self._held
        raw = step.action[self._sp].copy()
        if held is not None:
            if step.new_episode:
                self._release_held(out)
            else:
                d = raw - self._held_sp
                if self._sp_angle.any():
                    a = self._sp_angle
                    d[a] = d[a] - TWO_PI * np.round(d[a] / TWO_PI)
                held.action[self._sp] = d
                self.steps_out += 1
                out.append(held)
        self._held, self._held_sp = step, raw

    def _release_held(self, out: list) -> None:
        """The last step of a segment: no set-point follows, its set-point actions are 0."""
        held = self._held
        if held is None:
            return
        held.action[self._sp] = 0.0
        held.action_known = False
        self._held = self._held_sp = None
        self.steps_out += 1
        out.append(held)

    # -- reporting -----------------------------------------------------------------------
    def stats(self) -> dict:
        return {
            'steps': self.steps_out,
            'skipped_messages': dict(self.skipped),
            'skipped_by_topic': {f'{t}:{r}': n for (t, r), n in self.skipped_by_topic.items()},
            'dropped_steps': dict(self.dropped_steps),
            'received': dict(self.received),
            'missed_steps': self.missed_steps,
            'resets': self.resets,
        }

    def hints(self) -> list[str]:
        """Likely misconfigurations, in words (for diagnostics and error messages)."""
        hints = []
        for topic in self.spec.topics:
            bad = sum(n for (t, _), n in self.skipped_by_topic.items() if t == topic)
            if self.received[topic] == 0 and bad == 0:
                hints.append(f'no message on {topic} yet')
            elif self.received[topic] == 0:
                reasons = sorted(r for (t, r) in self.skipped_by_topic if t == topic)
                hints.append(f'every message on {topic} was rejected ({", ".join(reasons)})')
            reader = self._readers[topic]
            if reader.missing_joints:
                hints.append(f'{topic} lacks joint(s) {", ".join(sorted(reader.missing_joints)[:5])}')
            if self.skipped_by_topic[(topic, 'zero_stamp')]:
                hints.append(f'{topic} has zero header stamps (the publisher does not stamp)')
            jumps = self.skipped_by_topic[(topic, 'stamp_jump')]
            if jumps:
                hints.append(f'{jumps} message(s) on {topic} stamped negative or more than '
                             f'{self.spec.episode_gap} s away from the other topics (a second '
                             f'publisher on another clock? wall time instead of sim time?)')
        for reason, n in self.dropped_steps.most_common(3):
            if reason.startswith('no_match:'):
                hints.append(f'{n} steps had no {reason[9:]} message within '
                             f'{self.spec.tolerance} s (stamps from different clocks? '
                             f'tolerance too small?)')
        if self.missed_steps:
            what = (f'gaps in the {self.trigger} stamps' if self.trigger
                    else 'grid times without any message')
            hints.append(f'{self.missed_steps} steps missed ({what}, against a '
                         f'{(self.step_ns or 0) / 1e9:g} s step): messages lost before they '
                         f'reached the node, or a publisher that skipped steps')
        return hints
