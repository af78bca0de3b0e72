"""Compiled (numba) weighted second moments of the dynamics M-step over row blocks of
feature-major regressors: what the threads of :mod:`star_ros.model.parallel` run side by side.

``DynamicsData.XY`` is stored column-major, so its transpose (q, N) is feature-major at no
cost: every entry of a block's moment is one contiguous dot product over the rows, which the
compiler vectorizes, and a thread's run of blocks is one call that holds no GIL (the BLAS
path, a product per block and phase, does not scale from two threads on short blocks:
``bench/bench_parallel.py``).  One result per block; the caller adds them in block order.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ['weighted_moments_blocks', 'CHUNK']

#: rows per pass inside a block: the chunk of the q regressors stays in the L1/L2 cache
CHUNK = 512


@njit(cache=True, nogil=True, fastmath={'reassoc', 'contract', 'nsz'}, error_model='numpy')
def weighted_moments_blocks(XYT, gamma, phases, bounds, b0, b1, M_out):
    """``M_out[b, i]`` (q, q) = sum_t gamma[t, phases[i]] x_t x_t^T over the rows
    ``bounds[b] .. bounds[b+1]`` of blocks b0 .. b1-1; ``XYT`` (q, N) the regressors
    feature-major, ``gamma`` (N, K).  The sums inside a block are vectorized: a fixed order
    for given data and block, another than BLAS's (~1e-16 relative)."""
    q = XYT.shape[0]
    w = np.empty(CHUNK)
    wx = np.empty(CHUNK)
    for b in range(b0, b1):
        M = M_out[b]
        M[:, :, :] = 0.0
        for c0 in range(bounds[b], bounds[b + 1], CHUNK):
            c1 = min(c0 + CHUNK, bounds[b + 1])
            m = c1 - c0
            for p in range(phases.shape[0]):
                g = gamma[c0:c1, phases[p]]
                for i in range(m):
                    w[i] = g[i]
                for u in range(q):
                    xu = XYT[u, c0:c1]
                    for i in range(m):
                        wx[i] = w[i] * xu[i]
                    for v in range(u, q):
                        xv = XYT[v, c0:c1]
                        acc = 0.0
                        for i in range(m):
                            acc += wx[i] * xv[i]
                        M[p, u, v] += acc
        for p in range(phases.shape[0]):
            for u in range(q):
                for v in range(u + 1, q):
                    M[p, v, u] = M[p, u, v]
