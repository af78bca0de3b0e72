"""EM on the machine's cores: the E-step and the M-step's sums over rows in threads.

Each stage of an EM iteration is one GIL-free compiled call per thread on rows stored
feature-major (``softmaxkernels.py``, ``dynamicskernels.py``; the smoother of
``rangekernels.py`` per range of sequences), so plain threads (:mod:`.threadteam`) run them
side by side.  Threads and not numba's ``prange``: one team covers every stage and the glue
between, and numba's default threading layer (workqueue) is not thread-safe, while two fits
may run in one process.  Short numpy/BLAS calls per block, as before, do not scale: each
gives up and retakes the GIL, and OpenBLAS's tall-skinny products do not run side by side
(``bench/bench_tall_products.py``).

Determinism.  The rows are cut into fixed blocks (:func:`row_blocks`: a function of the
number of rows, not of the thread count); every per-row quantity is computed block by block
and every sum over rows is the sum of the blocks' sums taken in block order.  The threads only decide
which thread computes which blocks, so a fit with 1 and with 16 threads does the same
arithmetic in the same order: bit-identical results.  The time recursions run per range of
sequences (one per thread), but a sequence's recursion does not depend on the others, so
the split does not change a bit there either.  A batch of at most one block takes the
single-block path of ``em.py`` (the fit of before, to the bit).  Against that path a
multi-block fit differs only by the order of the sums over rows (~1e-16 relative).

BLAS stays single-threaded inside (``threads.blas_threads``, which ``StarModel.fit`` holds).
"""
from __future__ import annotations

import contextlib
import contextvars
import os
from typing import Callable, List, Optional, Sequence

import numpy as np

from .threadteam import ThreadTeam, releases_threads, team

__all__ = ['BLOCK_ROWS', 'available_threads', 'resolve_threads', 'ThreadTeam', 'EMPlan',
           'plan_for', 'active', 'current', 'ordered_sum', 'releases_threads', 'sum_rows']

#: the row blocks: a multiple of BLOCK_MULTIPLE of them (so that 2, 4, 8 or 16 threads get
#: equal shares), each of at most BLOCK_ROWS rows and, on small batches, at least
#: MIN_BLOCK_ROWS (large enough that a block's products amortize their calls): 500 x 200
#: samples make 16 blocks of 6,250 rows, 20,000 x 50 make 128 of 7,813
BLOCK_ROWS = 8192
MIN_BLOCK_ROWS = 2048
BLOCK_MULTIPLE = 16

#: feature-major copies an EMPlan keeps (the initial-state and the transition regressions)
FEATURE_MAJOR_KEPT = 4

#: environment variables that cap the default thread count (OpenMP / numba style limits)
THREAD_LIMIT_VARS = ('OMP_NUM_THREADS', 'NUMBA_NUM_THREADS')


def available_threads() -> int:
    """The default thread count: the cores this process may run on (its CPU affinity),
    capped by ``OMP_NUM_THREADS`` / ``NUMBA_NUM_THREADS`` when set and by an OpenMP limit of
    ``threadpoolctl.threadpool_limits`` when one is active."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:                    # not Linux
        n = os.cpu_count() or 1
    for var in THREAD_LIMIT_VARS:
        value = os.environ.get(var, '').split(',')[0].strip()
        if value.isdigit() and int(value) > 0:
            n = min(n, int(value))
    try:
        from threadpoolctl import threadpool_info
        omp = [i['num_threads'] for i in threadpool_info() if i.get('user_api') == 'openmp']
        if omp:
            n = min(n, min(omp))
    except ImportError:                       # threadpoolctl is a dependency; be lenient
        pass
    return max(1, n)


def resolve_threads(n_threads: Optional[int]) -> int:
    """``n_threads`` as a count: None or 0 -> :func:`available_threads`, else >= 1."""
    if n_threads is None or int(n_threads) == 0:
        return available_threads()
    if int(n_threads) < 0:
        raise ValueError(f'n_threads must be >= 0 (0 or None: all available cores), '
                         f'not {n_threads}')
    return int(n_threads)


def ordered_sum(items: Sequence):
    """items[0] + items[1] + ... in this order (the fixed reduction order)."""
    total = items[0]
    for x in items[1:]:
        total = total + x
    return total


def row_blocks(n_rows: int) -> List[tuple]:
    """[(start, stop)] of the fixed row blocks of ``n_rows`` rows (a function of n_rows
    alone, see BLOCK_ROWS)."""
    G = BLOCK_MULTIPLE
    n = G * -(-n_rows // (G * BLOCK_ROWS))
    n = max(1, min(n, n_rows // MIN_BLOCK_ROWS))
    bounds = [n_rows * i // n for i in range(n + 1)]
    return list(zip(bounds[:-1], bounds[1:]))


def sequence_ranges(batch, n: int) -> List[tuple]:
    """[(r0, r1)] ranks of sequences cut into n ranges of about equal numbers of rows."""
    S = batch.n_seq
    rows = np.cumsum(batch.lengths[batch.order])
    cuts = np.searchsorted(rows, rows[-1] * np.arange(1, n) / n, side='left') + 1
    bounds = np.unique(np.r_[0, np.minimum(cuts, S), S])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def block_runs(bounds, n: int) -> List[tuple]:
    """[(b0, b1)] at most n contiguous runs of the blocks whose first rows are ``bounds``
    (B+1,), of about equal rows."""
    bounds = np.asarray(bounds)
    B = len(bounds) - 1
    n = max(1, min(n, B))
    rows = bounds[1:] - bounds[0]
    cuts = np.searchsorted(rows, rows[-1] * np.arange(1, n) / n, side='left') + 1
    edges = np.unique(np.r_[0, np.minimum(cuts, B), B])
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


_ACTIVE: contextvars.ContextVar = contextvars.ContextVar('star_ros_em_plan', default=None)


@contextlib.contextmanager
def active(plan: Optional['EMPlan']):
    """Make ``plan`` the one the M-step's sums over rows consult (:func:`current`); None
    runs them in one piece (an initialization's sub-problem inside a fit, say)."""
    token = _ACTIVE.set(plan)
    try:
        yield plan
    finally:
        _ACTIVE.reset(token)


def current() -> Optional['EMPlan']:
    return _ACTIVE.get()


def sum_rows(X: np.ndarray) -> np.ndarray:
    """``X.sum(0)`` for X (N,), (N, a) or (N, a, b); under an active plan with several blocks
    of N rows, the blocks' products with ones in threads, added in block order (numpy's sum
    over rows strides through them: ~20x slower on the E-step's (N, K, K) pair marginals).
    Without a plan it is ``X.sum(0)`` itself (the single-block path's arithmetic)."""
    plan = current()
    if plan is None or len(plan.blocks(X.shape[0])) <= 1 or X.ndim > 3:
        return X.sum(0)

    def block(a, z):
        ones, part = np.ones(z - a), X[a:z]
        if part.ndim < 3:
            return ones @ part
        return np.stack([ones @ part[:, i] for i in range(part.shape[1])])
    return ordered_sum(plan.map_rows(block, X.shape[0]))


class EMPlan:
    """The blocks and threads of one EM problem (see the module docstring).  The E-step is
    :meth:`e_step`; inside :func:`active` the dynamics moments and the softmax regressions
    of the M-step sum their row blocks through :meth:`map_rows`."""

    def __init__(self, batch, n_threads: int):
        self.n_threads = int(n_threads)
        self.n_rows = batch.n_samples
        self.rows = row_blocks(batch.n_samples)
        self.sequences = sequence_ranges(batch, self.n_threads)
        self._work = None
        self._feature_major: dict = {}
        self._buffers: dict = {}
        self._runs: dict = {}

    @property
    def team(self) -> ThreadTeam:
        """The process's current team of n_threads (a fit's end may have closed the last)."""
        return team(self.n_threads)

    def blocks(self, n_rows: int) -> List[tuple]:
        return self.rows if n_rows == self.n_rows else row_blocks(n_rows)

    def map_rows(self, fn: Callable, n_rows: int) -> list:
        """[fn(start, stop)] over the fixed row blocks of ``n_rows`` rows, in block order."""
        return self.team.map(lambda ab: fn(*ab), self.blocks(n_rows))

    def map_block_runs(self, fn: Callable, bounds: np.ndarray) -> None:
        """fn(b0, b1) once per thread, on contiguous runs of the blocks whose first rows are
        ``bounds`` (B+1,), the runs of about equal rows: for a kernel that loops over its
        blocks in one call and writes a result per block (the caller adds them in order)."""
        key = (tuple(bounds.tolist()), self.n_threads)
        runs = self._runs.get(key)
        if runs is None:
            if len(self._runs) >= 64:            # pruned regressions: bounds of their own
                self._runs.clear()
            runs = self._runs[key] = block_runs(bounds, self.n_threads)
        self.team.map(lambda run: fn(*run), runs)

    def map_row_runs(self, fn: Callable, n_rows: int) -> None:
        """fn(a, z) once per thread, on contiguous runs of the fixed row blocks of ``n_rows``
        rows: for per-row work (no sums over rows), whose results do not depend on the
        split."""
        blocks = self.blocks(n_rows)
        bounds = np.array([a for a, _ in blocks] + [n_rows])
        self.map_block_runs(lambda b0, b1: fn(int(bounds[b0]), int(bounds[b1])), bounds)

    def buffer(self, name: str, shape: tuple, dtype=np.float64) -> np.ndarray:
        """A work array of ``shape`` kept between calls under ``name`` (its contents are
        the last user's): the M-step's regressions run one after another, and reusing their
        arrays spares the page faults of fresh ones (~0.3 ms per M-step on 500 x 200)."""
        size = int(np.prod(shape))
        buf = self._buffers.get(name)
        if buf is None or buf.size < size or buf.dtype != dtype:
            buf = self._buffers[name] = np.empty(max(size, 1), dtype=dtype)
        return buf[:size].reshape(shape)

    def feature_major(self, X: np.ndarray) -> np.ndarray:
        """(d, N) C-contiguous copy of the rows ``X`` (N, d), kept while the same memory is
        asked for again (the K regressions of an M-step, the M-steps of a fit): the caller
        does not change ``X`` in place.  An entry holds its ``X``, so that memory cannot be
        another array's while the entry is kept (the FEATURE_MAJOR_KEPT used last)."""
        key = (X.__array_interface__['data'][0], X.shape, X.strides)
        cache = self._feature_major
        entry = cache.pop(key, None)          # re-inserted last: the least recent goes first
        if entry is None:
            if len(cache) >= FEATURE_MAJOR_KEPT:
                del cache[next(iter(cache))]
            entry = (X, np.ascontiguousarray(X.T))
        cache[key] = entry
        return entry[1]


def plan_for(batch, n_threads: Optional[int]) -> Optional[EMPlan]:
    """The EMPlan of a batch, or None when it is one block (nothing to split)."""
    if len(row_blocks(batch.n_samples)) <= 1:
        return None
    return EMPlan(batch, resolve_threads(n_threads))
