"""Tall-skinny products from two threads (prints figures, asserts nothing).

The M-step's sums over rows are products A.T @ B of tall, narrow blocks: a block of ~6,250
rows (500 x 200 data: 16 blocks) against 6-28 columns (the dynamics moments of [s, a, 1],
the softmax regressions' gradients and Hessians).  When they were BLAS calls per block, the
iteration scaled far below the machine's ceiling; this bench isolated why, on those shapes,
and is why the blocked path now runs them as feature-major numba kernels
(``star_ros/model/softmaxkernels.py``, ``dynamicskernels.py``):

- OpenBLAS (numpy's, one thread per call as ``StarModel.fit`` holds it) called from one and
  from two Python threads at once;
- a numba ``nogil`` kernel of the same product, the rows taken in tiles of ``TILE`` that are
  transposed into a small buffer so that every output entry is a contiguous dot product
  (what a compiler vectorizes), from one and from two threads;
- the numba product on data stored feature-major ((a, N) and (b, N)), where it needs no
  transposing: what a feature-major layout of the M-step's per-row arrays would allow;
- for contrast, a compute-heavy 200 x 200 dgemm and an elementwise product of the same block.

Per call: the time at one thread (min over rounds, per call), and the speedup of two threads
each doing the same number of calls (2.0 = side by side).  The numba kernel sums in another
order than BLAS (difference printed, ~1e-16 relative).

Usage: .venv/bin/python bench/bench_tall_products.py [--rounds N] [--calls N]
"""
from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numba as nb
import numpy as np
from threadpoolctl import threadpool_limits

TILE = 256
SHAPES = ((6250, 12, 12), (6250, 28, 6), (6250, 9, 9))     # (rows, columns of A, of B)


@nb.njit(nogil=True, fastmath=True, cache=False)
def tall_product(A, B, out):
    """out = A.T @ B for C-contiguous A (N, a), B (N, b): tiles of rows transposed, then dots."""
    n, a = A.shape
    b = B.shape[1]
    At = np.empty((a, TILE))
    Bt = np.empty((b, TILE))
    out[:] = 0.0
    for t0 in range(0, n, TILE):
        m = min(TILE, n - t0)
        for r in range(m):
            for i in range(a):
                At[i, r] = A[t0 + r, i]
            for j in range(b):
                Bt[j, r] = B[t0 + r, j]
        for i in range(a):
            for j in range(b):
                s = 0.0
                for r in range(m):
                    s += At[i, r] * Bt[j, r]
                out[i, j] += s


@nb.njit(nogil=True, fastmath=True, cache=False)
def feature_major_product(At, Bt, out):
    """out = At @ Bt.T for C-contiguous At (a, N), Bt (b, N): the same product on data stored
    feature-major, each output entry one contiguous dot product, no transposing."""
    a, n = At.shape
    b = Bt.shape[0]
    for i in range(a):
        for j in range(b):
            s = 0.0
            for r in range(n):
                s += At[i, r] * Bt[j, r]
            out[i, j] = s


def _timed(fn, threads: int, calls: int) -> float:
    t = time.perf_counter()
    if threads == 1:
        fn(2 * calls)
    else:
        with ThreadPoolExecutor(threads) as ex:
            list(ex.map(lambda _: fn(calls), range(threads)))
    return time.perf_counter() - t


def _row(name: str, fn, calls: int, rounds: int) -> None:
    fn(5)
    one = min(_timed(fn, 1, calls) for _ in range(rounds))
    two = min(_timed(fn, 2, calls) for _ in range(rounds))
    print(f'  {name:<44} {1e6 * one / (2 * calls):8.1f} us per call at 1 thread;'
          f' 2 threads x{one / two:.2f}')


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rounds', type=int, default=5)
    ap.add_argument('--calls', type=int, default=300)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f'tall-skinny products from two threads  (numpy {np.__version__}, {os.cpu_count()} CPUs, '
          f'load {os.getloadavg()[0]:.2f}; min over {args.rounds} rounds of {args.calls} calls '
          f'per thread)')
    with threadpool_limits(1, 'blas'):
        G = rng.random((200, 200))
        _row('OpenBLAS dgemm 200 x 200 (compute-heavy)', lambda c: [G @ G for _ in range(c)],
             args.calls // 3, args.rounds)
        for n, a, b in SHAPES:
            A, B = rng.random((n, a)), rng.random((n, b))
            out = np.empty((a, b))
            tall_product(A, B, out)
            diff = np.abs(out - A.T @ B).max() / np.abs(out).max()
            print(f'[{n} x {a}].T @ [{n} x {b}]  (numba - BLAS: {diff:.1e} relative)')
            _row('OpenBLAS  A.T @ B', lambda c: [A.T @ B for _ in range(c)], args.calls, args.rounds)

            def nb_calls(c, A=A, B=B):
                o = np.empty((A.shape[1], B.shape[1]))
                for _ in range(c):
                    tall_product(A, B, o)
            _row('numba tiles of %d rows, dot products' % TILE, nb_calls, args.calls, args.rounds)
            At, Bt = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)

            def fm_calls(c, At=At, Bt=Bt):
                o = np.empty((At.shape[0], Bt.shape[0]))
                for _ in range(c):
                    feature_major_product(At, Bt, o)
            _row('numba on feature-major data (a, N), (b, N)', fm_calls, args.calls, args.rounds)
            _row('elementwise A * A (same block, numpy)', lambda c: [A * A for _ in range(c)],
                 args.calls, args.rounds)
    print(f'load at the end {os.getloadavg()[0]:.2f}')


if __name__ == '__main__':
    main()
