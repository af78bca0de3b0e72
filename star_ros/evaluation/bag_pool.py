"""Bag reading for the trainer and ``evaluate``: every bag read and assembled once, in a pool of processes when
there are many (reading is Python-bound: threads would wait on each other), results in the
order of the bags; and the progress bar on stderr.

The pool's processes fork from a ``forkserver`` (a fresh interpreter that imports the
assembler once: nothing of the trainer's state, no forked threads; ``spawn`` where there is
no forkserver) and each loads the task spec once.  Results come back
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

#: bags are read in the trainer's own process when they are fewer than this or hold fewer
#: bytes than POOL_MIN_BYTES: reading costs ~2.5 ms of CPU per 10 kB of bag (measured on
#: 40 kB one-episode bags) and the pool's start-up ~1-2 s (one interpreter importing the
#: assembler; the workers fork from it), so the pool pays from some 10 MB of bags
POOL_MIN_BAGS = 8
POOL_MIN_BYTES = 10 * 2 ** 20
#: what the pool's server process imports once before it forks the workers
PRELOAD = ['star_ros.assembler', 'star_ros.bags', 'star_ros.taskspec']


@functools.lru_cache(maxsize=4)
def _spec(task):
    from star_ros.taskspec import load_task_spec
    return load_task_spec(task)


def read_one(path: str, task, min_transitions: int, allow_partial: bool):
    """(episodes, stats) of one bag, or (None, the BagError's message)."""
    from star_ros.bags import BagError
    from star_ros.assembler import load_bag
    try:
        res = load_bag(path, task if not isinstance(task, (str, Path)) else _spec(task),
                       min_transitions=min_transitions,
                       allow_partial=allow_partial)
    except BagError as exc:
        return None, str(exc)
    stats = dict(res.stats)
    if res.first_skipped:                   # where the first bad message of each kind was
        stats['first_skipped'] = dict(res.first_skipped)
    return res.episodes, stats


def read_bags(bags: Sequence, task, min_transitions: int, allow_partial: bool,
              jobs: int) -> Iterator[tuple]:
    """Yield (bag, episodes, stats) -- or (bag, None, error message) -- in bag order, read
    by ``jobs`` processes (in this one for ``jobs`` <= 1 or fewer than POOL_MIN_BAGS bags).
    ``task`` is the spec's path or shipped name (each worker loads it), or a loaded TaskSpec
    (read in this process)."""
    args = [(str(b), task, min_transitions, allow_partial) for b in bags]
    if jobs <= 1 or not isinstance(task, (str, Path)) or len(bags) < POOL_MIN_BAGS or bag_bytes(bags) < POOL_MIN_BYTES:
        for b, a in zip(bags, args):
            yield (b,) + read_one(*a)
        return
    n = min(jobs, len(bags))
    pool = ProcessPoolExecutor(n, mp_context=_context())
    try:
        chunk = max(1, min(16, len(bags) // (4 * n)))
        results = pool.map(read_one, *zip(*args), chunksize=chunk)
        for b, res in zip(bags, results):
            yield (b,) + res
    finally:                  # a bad bag (or Ctrl-C) stops the reading of the others
        pool.shutdown(wait=True, cancel_futures=True)


def bag_bytes(bags: Sequence) -> int:
    """Total size of the bags' files (a bag is a directory or one file; missing: 0)."""
    total = 0
    for b in map(Path, bags):
        files = b.iterdir() if b.is_dir() else [b] if b.exists() else []
        total += sum(f.stat().st_size for f in files if f.is_file())
    return total


def _context():
    """forkserver (the workers fork from a clean process that imported PRELOAD once; never
    from the trainer, whose threads a fork would copy half-way) where there is one, else
    spawn."""
    from multiprocessing import get_all_start_methods
    if 'forkserver' not in get_all_start_methods():
        return get_context('spawn')
    ctx = get_context('forkserver')
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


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
            'dropped_steps': stats['dropped_steps'], 'skipped_messages': stats['skipped_messages'],
            **({'first_skipped': stats['first_skipped']} if 'first_skipped' in stats else {})}


def bag_line(b, summary: dict) -> tuple:
    """(the per-bag progress line, how many steps and messages were skipped)."""
    skipped = sum(summary['skipped_messages'].values()) + sum(summary['dropped_steps'].values())
    return (f'{b}: {summary["episodes"]} episode(s), {summary["transitions"]} transitions'
            + (f', {skipped} skipped ({summary["dropped_steps"]} '
               f'{summary["skipped_messages"]})' if skipped else '')), skipped
