"""Stamps and episodes of the :class:`~star_ros.assembler.Assembler`: stray stamps waiting aside
(a new time base or ``stamp_jump``), step slots (episodes, indices, missed steps against the
running median interval), triggers and period-grid times entering the pending queue.  No rclpy.

A mixin: the state it works on is set up in ``Assembler.__init__`` / ``_full_reset``.  Its
methods are the Assembler's own (no wrapper frames on the per-message path).
"""
from __future__ import annotations

__all__ = ['TimeBase']

MEDIAN_WINDOW = 31        # trigger intervals of the running median step
MEDIAN_EVERY = 8          # the median is recomputed every this many intervals
MIN_INTERVALS = 4         # intervals needed before missed steps are detected


class TimeBase:
    """Stamp / episode bookkeeping of the Assembler (mixin)."""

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
