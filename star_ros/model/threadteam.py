"""A team of threads for EM: the caller's and n - 1 workers that map a function over
contiguous runs of items (:class:`ThreadTeam`), one team per thread count in the process
(:func:`team`), stopped when the last fit using them returns (:func:`releases_threads`).
:mod:`.parallel` decides what the threads compute; this module only runs it.
"""
from __future__ import annotations

import atexit
import functools
import os
import threading
from typing import Callable, Sequence

import numpy as np

__all__ = ['ThreadTeam', 'team', 'releases_threads', 'polling_allowed', 'WORKER_POLL_S',
           'CALLER_POLL_S']

#: how long a worker polls for its next run before it sleeps on its lock (the Python
#: between two maps of an EM iteration: a Newton step's solve, the M-step's small fits)
WORKER_POLL_S = 1e-3
#: how long the caller polls for the workers' results before it sleeps (the workers run
#: a share like the caller's own, so they are usually done within a few ms)
CALLER_POLL_S = 5e-3


def polling_allowed(n: int) -> bool:
    """Whether a team of ``n`` threads polls (:mod:`.spinwait`) before sleeping: not when
    ``OMP_WAIT_POLICY=passive`` (the OpenMP runtimes' switch, honoured here the same way)
    nor when the team has more threads than the cores this process may run on (a polling
    thread would then hold a core another thread of the team needs)."""
    if os.environ.get('OMP_WAIT_POLICY', '').strip().lower() == 'passive':
        return False
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:                    # not Linux
        cores = os.cpu_count() or 1
    return n <= cores


class ThreadTeam:
    """``n`` threads (the caller's and n - 1 workers) that map a function over items: the
    items are split into n contiguous runs, one per thread; results in item order.

    A worker is handed its run through a lock, and the caller waits for the results on
    one; before sleeping on it each side polls a flag for a bounded time with the GIL
    released (``poll``; :func:`polling_allowed`), so that the ~20 maps of an EM iteration
    do not each wait for a sleeping vCPU to wake: a trivial map costs ~15 us against
    ~55 us sleeping (2-vCPU VM; bench/bench_parallel.py prints both).  One map at a time uses the
    workers: a map that finds them busy (another fit's map, or a map inside a map) runs its
    items in its own thread, with the same results."""

    def __init__(self, n: int, poll: bool | None = None):
        self.n = int(n)
        self.poll = polling_allowed(self.n) if poll is None else bool(poll)
        worker_polls = caller_polls = 0
        if self.poll and self.n > 1:
            from .spinwait import polls_per_second
            rate = polls_per_second()
            worker_polls, caller_polls = int(rate * WORKER_POLL_S), int(rate * CALLER_POLL_S)
        self._caller_polls = caller_polls
        self._workers = [_Worker(worker_polls) for _ in range(self.n - 1)]
        self._busy = threading.Lock()

    def map(self, fn: Callable, items: Sequence) -> list:
        n = min(self.n, len(items))
        if n <= 1 or not self._workers or not self._busy.acquire(blocking=False):
            return [fn(x) for x in items]     # closed or busy: the same results, one thread
        try:
            m = len(items)
            cuts = [(m * i + n // 2) // n for i in range(n + 1)]      # equal runs, rounded
            runs = [items[cuts[i]:cuts[i + 1]] for i in range(n)]
            workers = self._workers[:n - 1]
            for worker, run in zip(workers, runs[1:]):
                worker.start(fn, run)
            try:
                out = _run(fn, runs[0])
            finally:
                done = [worker.finish(self._caller_polls) for worker in workers]
            for ok, value in done:
                if not ok:
                    raise value
                out.extend(value)
            return out
        finally:
            self._busy.release()

    def close(self):
        with self._busy:                      # not while a map uses the workers
            workers, self._workers = self._workers, []
        for worker in workers:
            worker.stop()


class _Worker:
    """A thread that runs ``_run(fn, run)`` each time it is started; ``finish`` waits for
    it and returns (True, results) or (False, the exception).

    Each run is one release of ``_go`` and, once done, one release of ``_done``: the
    sleeping hand-off.  Beside the locks, ``_flags`` counts the runs started (GO, written by
    the caller) and finished (DONE, by the worker); a side that polls (``polls`` > 0) and
    sees the count move takes the lock at once.  The counts only spare the sleep: every
    run still goes through both locks."""

    GO, DONE = 0, 8                        # 64 bytes apart: one cache line each

    def __init__(self, polls: int = 0):
        self._go, self._done = threading.Lock(), threading.Lock()
        self._go.acquire()
        self._done.acquire()
        self._polls = int(polls)
        self._flags = np.zeros(16, np.int64)
        self._started = 0                  # runs handed over (the caller's count)
        self._task = self._result = None
        self._thread = threading.Thread(target=self._loop, name='star_ros_em', daemon=True)
        self._thread.start()

    def _loop(self):
        finished = 0
        self._wait_for_run(-1, finished)
        while True:
            self._go.acquire()
            task = self._task
            if task is None:
                return
            try:
                self._result = (True, _run(*task))
            except BaseException as exc:      # handed to the mapping thread, raised there
                self._result = (False, exc)
            finished += 1
            self._done.release()
            self._wait_for_run(self.DONE, finished)

    def _wait_for_run(self, i_store: int, finished: int):
        """Publish DONE = finished (i_store >= 0) and poll for the next run, GIL released."""
        if self._polls:
            from .spinwait import poll_until_changed
            poll_until_changed(self._flags, i_store, finished, self.GO, finished, self._polls)

    def start(self, fn, run):
        self._task = (fn, run)
        self._started += 1
        self._go.release()
        self._flags[self.GO] = self._started      # after the release: seen => lock free

    def finish(self, polls: int = 0):
        if polls and self._polls:
            from .spinwait import poll_until_changed
            poll_until_changed(self._flags, -1, 0, self.DONE, self._started - 1, polls)
        self._done.acquire()
        result, self._result, self._task = self._result, None, None
        return result

    def stop(self):
        self._task = None
        self._started += 1
        self._go.release()
        self._flags[self.GO] = self._started
        self._thread.join()


def _run(fn, items) -> list:
    return [fn(x) for x in items]


_TEAMS: dict = {}
_LOCK = threading.Lock()
_USERS = [0]


def team(n: int) -> ThreadTeam:
    """The process's team of ``n`` threads (shared by the fits running at the time)."""
    with _LOCK:
        t = _TEAMS.get(n)
        if t is None:
            t = _TEAMS[n] = ThreadTeam(n)
        return t


@atexit.register
def _close_teams():
    with _LOCK:
        teams = list(_TEAMS.values())
        _TEAMS.clear()
    for t in teams:
        t.close()


def releases_threads(fn):
    """Decorate a batch method (``StarModel.fit``): when the last such call running in the
    process returns, the teams' threads are stopped.  A process between fits then has one
    thread again, so code that forks only a single-threaded process (the simulator's
    dataset, the demo's seeds) still forks, and a forked child never inherits a pool
    whose threads it does not have."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _LOCK:
            _USERS[0] += 1
        try:
            return fn(*args, **kwargs)
        finally:
            with _LOCK:
                _USERS[0] -= 1
                last = _USERS[0] == 0
            if last:
                _close_teams()
    return wrapper


if hasattr(os, 'register_at_fork'):       # a child has none of its parent's threads
    os.register_at_fork(after_in_child=_TEAMS.clear)
