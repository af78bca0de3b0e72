"""The trainer's bag reading: every bag read and assembled once, in a pool of processes when
there are many (reading is Python-bound: threads would wait on each other), results in the
order of the bags; and the progress bar on stderr.

The pool's processes are started with ``spawn`` (a fresh interpreter: nothing of the
trainer's state, no forked threads) and each loads the task spec once.  Results come back
in bag order whatever order the workers finish in, so a pooled read gives the same
trajectories, per-bag summaries and first error as a serial one.  (The pool's own pipes
carry the results between the trainer's processes; no file is ever unpickled.)
"""
from __future__ import annotations

import functools
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Iterator, Sequence

__all__ = ['read_bags', 'ProgressBar', 'POOL_MIN_BAGS']

#: fewer bags than this are read in the trainer's own process (a worker's start-up costs
#: about as much as reading a few small bags)
POOL_MIN_BAGS = 8


@functools.lru_cache(maxsize=4)
def _spec(task):
    from star_ros.taskspec import load_task_spec
    return load_task_spec(task)


def read_one(path: str, task, min_transitions: int, allow_partial: bool):
    """(episodes, stats) of one bag, or (None, the BagError's message)."""
    from star_ros.bags import BagError
    from star_ros.assembler import load_bag
    try:
        res = load_bag(path, _spec(task), min_transitions=min_transitions,
                       allow_partial=allow_partial)
    except BagError as exc:
        return None, str(exc)
    return res.episodes, res.stats


def read_bags(bags: Sequence, task, min_transitions: int, allow_partial: bool,
              jobs: int) -> Iterator[tuple]:
    """Yield (bag, episodes, stats) -- or (bag, None, error message) -- in bag order, read
    by ``jobs`` processes (in this one for ``jobs`` <= 1 or fewer than POOL_MIN_BAGS bags).
    ``task`` is the spec's path or shipped name (each worker loads it)."""
    args = [(str(b), task, min_transitions, allow_partial) for b in bags]
    if jobs <= 1 or len(bags) < POOL_MIN_BAGS:
        for b, a in zip(bags, args):
            yield (b,) + read_one(*a)
        return
    n = min(jobs, len(bags))
    pool = ProcessPoolExecutor(n, mp_context=get_context('spawn'))
    try:
        chunk = max(1, min(16, len(bags) // (4 * n)))
        results = pool.map(read_one, *zip(*args), chunksize=chunk)
        for b, res in zip(bags, results):
            yield (b,) + res
    finally:                  # a bad bag (or Ctrl-C) stops the reading of the others
        pool.shutdown(wait=True, cancel_futures=True)


class ProgressBar:
    """``label  i/n [#####.....] 12.3 s`` on one line of stderr, redrawn at most 10 times a
    second; no bar when stderr is not a terminal (``note`` lines only: logs keep their
    per-item lines), nothing at all when ``quiet``.  ``note(text)`` prints a line above
    the bar."""

    def __init__(self, label: str, total: int, quiet: bool = False, stream=None,
                 width: int = 30, clock: Callable[[], float] = time.monotonic):
        self.stream = stream or sys.stderr
        self.quiet = bool(quiet)
        self.enabled = not quiet and bool(getattr(self.stream, 'isatty', lambda: False)())
        self.label, self.total, self.width, self.clock = label, max(1, int(total)), width, clock
        self.done = 0
        self.t0 = clock()
        self._last = -1.0

    def update(self, n: int = 1) -> None:
        self.done += n
        now = self.clock()
        if self.enabled and (now - self._last >= 0.1 or self.done >= self.total):
            self._last = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        filled = int(self.width * min(self.done, self.total) / self.total)
        bar = '#' * filled + '.' * (self.width - filled)
        self.stream.write(f'\r{self.label} {self.done}/{self.total} [{bar}] '
                          f'{now - self.t0:.1f} s')
        self.stream.flush()

    def note(self, text: str) -> None:
        if self.enabled:
            self.stream.write('\r\x1b[2K' + text + '\n')
            self._draw(self.clock())
        elif not self.quiet:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.enabled:
            self.stream.write('\n')
            self.stream.flush()


def bag_summary(b, episodes, stats) -> dict:
    """The per-bag entry of the model file's metadata."""
    return {'bag': str(Path(b).resolve()), 'episodes': len(episodes),
            'transitions': int(sum(e.T for e in episodes)),
            'dropped_steps': stats['dropped_steps'], 'skipped_messages': stats['skipped_messages']}


def bag_line(b, summary: dict) -> tuple:
    """(the per-bag progress line, how many steps and messages were skipped)."""
    skipped = sum(summary['skipped_messages'].values()) + sum(summary['dropped_steps'].values())
    return (f'{b}: {summary["episodes"]} episode(s), {summary["transitions"]} transitions'
            + (f', {skipped} skipped ({summary["dropped_steps"]} '
               f'{summary["skipped_messages"]})' if skipped else '')), skipped
