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

__all__ = ['ThreadTeam', 'team', 'releases_threads']


class ThreadTeam:
    """``n`` threads (the caller's and n - 1 workers) that map a function over items: the
    items are split into n contiguous runs, one per thread; results in item order.

    A worker is handed its run through a lock (~15 us on this 2-vCPU VM, against ~60 us
    for a ThreadPoolExecutor's future; an EM iteration makes ~15 maps).  One map at a time
    uses the workers: a map that finds them busy (another fit's map, or a map inside a map)
    runs its items in its own thread, with the same results."""

    def __init__(self, n: int):
        self.n = int(n)
        self._workers = [_Worker() for _ in range(self.n - 1)]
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
                done = [worker.finish() for worker in workers]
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
    it and returns (True, results) or (False, the exception)."""

    def __init__(self):
        self._go, self._done = threading.Lock(), threading.Lock()
        self._go.acquire()
        self._done.acquire()
        self._task = self._result = None
        self._thread = threading.Thread(target=self._loop, name='star_ros_em', daemon=True)
        self._thread.start()

    def _loop(self):
        while True:
            self._go.acquire()
            task = self._task
            if task is None:
                return
            try:
                self._result = (True, _run(*task))
            except BaseException as exc:      # handed to the mapping thread, raised there
                self._result = (False, exc)
            self._done.release()

    def start(self, fn, run):
        self._task = (fn, run)
        self._go.release()

    def finish(self):
        self._done.acquire()
        result, self._result, self._task = self._result, None, None
        return result

    def stop(self):
        self._task = None
        self._go.release()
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
