"""The time base of the :class:`~star_ros.assembler.Assembler`: stray stamps waiting aside (a new
time base or ``stamp_jump``), step slots (episodes, indices, missed steps against the running
median interval) and the grid times of period stepping.  No rclpy.

:class:`TimeBase` is an object the Assembler owns.  It decides; the Assembler acts: a slot
that opens an episode, or a confirmed jump back of the stamps, is returned to the Assembler,
which first resolves what still waits.  Counting a rejected message goes through the
``count(topic, reason, detail)`` it is given (the Assembler's counters).

Losses and episode boundaries.  A trigger gap longer than episode_gap opens an episode only
when nothing says it was a loss: it is a *lost stretch* (its steps counted in
``missed_steps``, the stretch in ``loss_gaps``, the next step starts a segment of the same
episode) when the other topics kept coming during it (no hole longer than episode_gap in the
stamps of all topics together), when the middleware reported lost messages since the last
step (:meth:`note_lost`), or when episodes are marked explicitly (:meth:`mark_episode`; with
markers a gap never opens an episode).  The trigger's receive rate is not used: a
simulator's episode boundary (its clock jumps ahead at the step rate) and a burst of losses
(the publisher kept sending) look the same in it.  A stamp going back on the trigger (a
wall clock stepped back by less than episode_gap) is counted once per jump in
``jumps_back`` and the next step starts a segment: a transition is never built across it.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

__all__ = ['MEDIAN_WINDOW', 'TimeBase']

MEDIAN_WINDOW = 31        # trigger intervals of the running median step
MEDIAN_EVERY = 8          # the median is recomputed every this many intervals
MIN_INTERVALS = 4         # intervals needed before missed steps are detected


class TimeBase:
    """Stamps and episodes: which stamps belong to the current time base, where each step
    goes (episode, index), how many steps are missing between two steps.

    Parameters
    ----------
    gap_ns, tol_ns, period_ns
        The task spec's episode gap, tolerance and period (None: trigger stepping), in ns.
    single_topic
        The spec has one topic only (two of its messages confirm a new time base).
    trigger
        The trigger topic (None: period stepping).
    count
        ``count(topic, reason, detail)``: counts a message rejected as ``stamp_jump``.
    """

    def __init__(self, *, gap_ns: int, tol_ns: int, period_ns: int | None, single_topic: bool,
                 trigger: str | None, max_quarantine: int,
                 count: Callable[[str, str, str], None]):
        self.gap_ns, self.tol_ns, self.period_ns = gap_ns, tol_ns, period_ns
        self.single_topic, self.trigger = single_topic, trigger
        self.max_quarantine = max_quarantine
        self._count = count
        self.episode = -1
        self.missed_steps = 0                  # steps detected missing from stamp gaps
        self.loss_gaps = 0                     # gaps > episode_gap taken as losses
        self.jumps_back = 0                    # the stamps went back (small or large)
        self.markers = False                   # episodes are marked: gaps never open one
        self.step_ns: int | None = period_ns   # the reference step (period or median)
        self._intervals: deque = deque(maxlen=MEDIAN_WINDOW)
        self._n_intervals = 0
        self.restart()

    def restart(self) -> None:
        """Forget the current time base (an assembler reset, a jump back of the stamps)."""
        self.base: int | None = None           # newest accepted stamp of any topic
        self.last_step: int | None = None      # last trigger / grid time
        self.index = -1
        self._next_grid: int | None = None
        self._last_any: int | None = None
        self._quarantine: list = []            # (topic, stamp, msg): far from base
        self._q_base: int | None = None        # base when the quarantine began
        self._hole = 0                         # longest stamp hole (all topics) since a step
        self._loss_reported = False            # lost messages reported since the last step
        self._back = False                     # the trigger went back since the last step
        self._marked: int | None = None        # the next step at or after it opens an episode

    # -- stray stamps --------------------------------------------------------------------
    def is_stray(self, st: int) -> bool:
        """A stamp more than episode_gap from the newest accepted one."""
        return self.base is not None and abs(st - self.base) > self.gap_ns

    def hold_back(self, topic: str, st: int, msg) -> tuple[list, bool] | None:
        """A stray stamp waits aside.  A new time base (an episode starts, a bag is played
        again) once the trigger and another topic agree on it (a single topic: two of its
        messages): then ``(the messages that agree, True if time went back)``, else None."""
        q = self._quarantine
        if not q:
            self._q_base = self.base
        q.append((topic, st, msg))
        if len(q) > self.max_quarantine:
            t, s, _ = q.pop(0)
            self._count(t, 'stamp_jump', f'{s} is more than episode_gap from {self.base}')
        agree = [e for e in q if abs(e[1] - st) <= self.gap_ns]
        topics = {e[0] for e in agree}
        if self.single_topic:
            confirmed = len(agree) >= 2
        else:
            confirmed = len(topics) >= 2 and (self.trigger is None or self.trigger in topics)
        if not confirmed:
            return None
        self._quarantine = []
        for t, s, _ in q:
            if abs(s - st) > self.gap_ns:
                self._count(t, 'stamp_jump', f'{s} is far from the new time base {st}')
        went_back = st < self.base
        self.jumps_back += went_back
        return agree, went_back

    def accepting(self, st: int) -> None:
        """A message at ``st`` of the current base comes in: if time moved on at the old
        base, what waited aside were stray stamps."""
        if self._quarantine and st > self._q_base:
            for t, s, _ in self._quarantine:
                self._count(t, 'stamp_jump', f'{s} is more than episode_gap from {self._q_base}')
            self._quarantine = []

    def advance(self, st: int) -> None:
        """``st`` was accepted (in order on its topic)."""
        base = self.base
        if base is None:
            self.base = st
        elif st > base:
            if st - base > self._hole:
                self._hole = st - base
            self.base = st

    def went_back(self, st: int, last: int) -> None:
        """The trigger (period stepping: any topic) came stamped ``st`` before its last
        stamp ``last``: counted once per jump; the next step starts a segment."""
        if st < last and not self._back:
            self._back = True
            self.jumps_back += 1

    # -- what the middleware and the caller know -----------------------------------------
    def note_lost(self) -> None:
        """Messages were reported lost (a middleware event): a gap before the next step
        is a loss, not an episode boundary."""
        self._loss_reported = True

    def mark_episode(self, stamp_ns: int) -> None:
        """An explicit episode marker: the first step stamped at or after ``stamp_ns``
        opens a new episode; from now on gaps alone never do."""
        self.markers = True
        self._marked = int(stamp_ns)

    # -- step slots ----------------------------------------------------------------------
    def slot(self, t: int) -> tuple[int, int, bool, bool]:
        """Where a new step at ``t`` (a trigger stamp or a grid time) goes: ``(episode,
        index, brk, new_episode)``; ``brk``: steps are missing before it (it starts a
        segment).  A plain tuple: this runs once per step."""
        last = self.last_step
        self.last_step = t
        hole, self._hole = self._hole, 0
        marked = self._marked is not None and t >= self._marked
        if last is None or marked or (t - last > self.gap_ns and self._opens_episode(hole)):
            self._marked = None if marked else self._marked
            self._loss_reported = self._back = False
            self.episode += 1
            self.index = 0
            return self.episode, 0, False, True
        if t - last > self.gap_ns:              # a lost stretch, not a new episode
            self.loss_gaps += 1
            step = self.step_ns or self._interval_so_far()
            missed = max(0, int(round((t - last) / step)) - 1) if step else 0
            self.missed_steps += missed
        else:
            missed = self._missed_between(last, t) if self.period_ns is None else 0
        brk = missed > 0 or self._back or t - last > self.gap_ns
        self._loss_reported = self._back = False
        self.index += 1 + missed
        return self.episode, self.index, brk, False

    def _opens_episode(self, hole: int) -> bool:
        """A gap longer than episode_gap before this step opens an episode (see the module
        docstring for when it is a loss instead)."""
        return not self.markers and not self._loss_reported and hole > self.gap_ns

    def _interval_so_far(self) -> int | None:
        """The median of the few trigger intervals seen before the running median exists
        (None before the second step: a loss that early has no known length)."""
        if not self._intervals:
            return None
        ordered = sorted(self._intervals)
        return ordered[len(ordered) // 2]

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

    def grid_times(self, st: int) -> list[int]:
        """Period stepping: the grid times a message at ``st`` completes (counts the grid
        times with no message of any topic near them in ``missed_steps``)."""
        P = self.period_ns
        last = self._last_any
        if last is None or st - last > self.gap_ns:
            self._next_grid = -(-st // P) * P
            self.last_step = None
        elif st > last:
            first = (last + self.tol_ns) // P + 1
            final = -(-(st - self.tol_ns) // P) - 1
            self.missed_steps += max(0, final - first + 1)
        self._last_any = max(st, last or st)
        times = []
        while self._next_grid <= st:
            times.append(self._next_grid)
            self._next_grid += P
        return times
