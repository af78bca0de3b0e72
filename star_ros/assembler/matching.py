"""Step matching and assembly of the :class:`~star_ros.assembler.Assembler`, as two objects it
owns: :class:`Matcher` (each topic's recent messages and the steps waiting for them: a pending
step takes each buffered topic's closest message within tolerance, or waits, or is dropped)
and :class:`StepBuilder` (resolved values -> :class:`Step`: angles unwrapped, set-point actions
holding step t back until step t+1 gives its action).  No rclpy.
"""
from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from ..taskspec import field_def

__all__ = ['Matcher', 'Step', 'StepBuilder']

TWO_PI = 2.0 * math.pi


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


class Matcher:
    """Each topic's last stamp, the buffered topics' recent values, the pending steps.

    A pending step is ``[stamp, trigger_values, episode, index, valid, brk]``;
    :meth:`resolve` turns the ones that can be decided into
    ``(stamp, values, episode, index, brk, reason)`` (``reason`` None: complete).
    """

    def __init__(self, buffered: list[str], trigger: str | None, tol_ns: int, buffer_len: int):
        self.buffered, self.trigger = buffered, trigger
        self.tol_ns, self.buffer_len = tol_ns, buffer_len
        self.clear()

    def clear(self) -> None:
        self.buffers = {t: deque(maxlen=self.buffer_len) for t in self.buffered}
        self.last_stamp: dict[str, int] = {}
        self.pending: deque = deque()

    def match(self, topic: str, t: int, force: bool):
        """('ok', values) | ('wait', None) | ('missing', None) for the step at t."""
        buf = self.buffers[topic]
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
        last_seen = self.last_stamp.get(topic)
        if last_seen is not None and last_seen > t + tol:
            return ('ok', best) if best is not None else ('missing', None)
        if force:
            return ('ok', best) if best is not None else ('missing', None)
        return ('wait', None)

    def resolve(self, force: bool, one: bool = False, all_: bool = False) -> list[tuple]:
        """The pending steps decided now, oldest first (``force``: the first, or with
        ``all_`` every one, takes what has arrived; ``one``: at most one)."""
        done = []
        first = True
        pending = self.pending
        while pending:
            t, tvals, ep, idx, valid, brk = pending[0]
            do_force = force and (all_ or first)
            first = False
            values = list(tvals) if tvals else []
            reason = None
            if not valid:
                reason = f'bad_trigger:{self.trigger}'
            else:
                for topic in self.buffered:
                    status, v = self.match(topic, t, do_force)
                    if status == 'wait':
                        return done
                    if status == 'missing':
                        reason = f'no_match:{topic}'
                        break
                    values += v
            pending.popleft()
            self._prune(t)
            done.append((t, values, ep, idx, brk, reason))
            if one:
                return done
        return done

    def _prune(self, t: int) -> None:
        lim = t - self.tol_ns
        for buf in self.buffers.values():
            # keep the newest entry even if old: it may still be the latest seen
            while len(buf) > 1 and buf[0][0] < lim:
                buf.popleft()


class StepBuilder:
    """Resolved step values -> :class:`Step` s, delivered in order.

    Parameters
    ----------
    n_state
        State dimension n (the values' first n entries after ``order``).
    order
        Permutation into [state, action] order, or None (already in it).
    unwrap
        State indices unwrapped within a segment.
    setpoint, setpoint_angle
        Action indices that are set-point differences, and which of them are angles.
    dropped_steps
        Counter of dropped steps by reason (the Assembler's).
    """

    def __init__(self, n_state: int, order, unwrap: np.ndarray, setpoint: np.ndarray,
                 setpoint_angle: np.ndarray, dropped_steps: Counter):
        self.n_state, self._order = n_state, order
        self._unwrap, self._sp, self._sp_angle = unwrap, setpoint, setpoint_angle
        self._has_unwrap, self._has_sp = bool(unwrap.size), bool(setpoint.size)
        self.dropped_steps = dropped_steps
        self.steps_out = 0
        self.clear()

    @classmethod
    def for_spec(cls, spec, buffered: list[str], dropped_steps: Counter) -> 'StepBuilder':
        """The StepBuilder of a task spec: a step's values come as the trigger's then each
        buffered topic's, in channel order; ``order`` puts them into [state, action] order."""
        chans = [*spec.state, *spec.action]
        order = [i for t in [spec.trigger, *buffered] if t is not None
                 for i, c in enumerate(chans) if c.topic == t]
        order = (None if order == list(range(len(chans)))
                 else np.argsort(np.array(order, dtype=np.intp)))
        unwrap = np.array([i for i, c in enumerate(spec.state) if c.unwrap], dtype=np.intp)
        sp = np.array([i for i, c in enumerate(spec.action) if c.setpoint], dtype=np.intp)
        sp_angle = np.array([field_def(spec.topics[c.topic], c.field).kind == 'angle'
                             for c in spec.action if c.setpoint], dtype=bool)
        return cls(spec.n_state, order, unwrap, sp, sp_angle, dropped_steps)

    def clear(self) -> None:
        self._break = True                           # next emitted step starts a segment
        self._prev_state: np.ndarray | None = None
        self._last_emitted_episode = None
        self._held: Step | None = None               # set-point actions: waits for step t+1
        self._held_sp: np.ndarray | None = None

    @property
    def holding(self) -> bool:
        """A set-point step waits for its successor."""
        return self._held is not None

    def start_segment(self) -> None:
        """The next step starts a segment (an episode began)."""
        self._break = True

    def complete(self, t, values, ep, idx, brk, reason, out: list) -> None:
        """A resolved step: delivered, or counted in ``dropped_steps`` under ``reason``."""
        if brk:                          # missed steps before this one
            self._segment_end(out)
        if reason is not None:
            self.dropped_steps[reason] += 1
            self._segment_end(out)
        else:
            self._deliver(self._emit(t, values, ep, idx), out)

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
        self.release_held(out)

    def _deliver(self, step: Step, out: list) -> None:
        if not self._has_sp:
            self.steps_out += 1
            out.append(step)
            return
        held = self._held
        raw = step.action[self._sp].copy()
        if held is not None:
            if step.new_episode:
                self.release_held(out)
            else:
                d = raw - self._held_sp
                if self._sp_angle.any():
                    a = self._sp_angle
                    d[a] = d[a] - TWO_PI * np.round(d[a] / TWO_PI)
                held.action[self._sp] = d
                self.steps_out += 1
                out.append(held)
        self._held, self._held_sp = step, raw

    def release_held(self, out: list) -> None:
        """The last step of a segment: no set-point follows, its set-point actions are 0."""
        held = self._held
        if held is None:
            return
        held.action[self._sp] = 0.0
        held.action_known = False
        self._held = self._held_sp = None
        self.steps_out += 1
        out.append(held)
