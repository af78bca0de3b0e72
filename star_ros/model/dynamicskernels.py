"""Compiled (numba) passes of the dynamics over rows stored feature-major: the emission
log-densities of the E-step and the weighted second moments of the M-step, what the threads
of :mod:`star_ros.model.parallel` run side by side.

Stored as (q, N), every product with the regressors is an axpy or a contiguous dot product
over the rows, which the compiler vectorizes, and a thread's share is one call that holds no
GIL (the BLAS path, a product per block and phase, does not scale from two threads on short
blocks: ``bench/bench_parallel.py``).  ``DynamicsData.XY`` is stored column-major, so its
transpose is feature-major at no cost.  The moments give one result per block, which the
caller adds in block order; the emissions are per row.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ['emission_log_density_rows', 'weighted_moments_blocks', 'CHUNK']

#: rows per pass inside a block: the chunk of the q regressors stays in the L1/L2 cache
CHUNK = 512


_JIT = dict(cache=True, nogil=True, fastmath={'reassoc', 'contract', 'nsz'}, error_model='numpy')


@njit(**_JIT)
def emission_log_density_rows(JT, G, logc, n, a, z, log_E):
    """``log_E[t, k] = logc[k] - |G_k x_t|^2 / 2`` for the rows a .. z-1: ``JT`` (P, N) the
    emission regressors [s' - s, s, a, 1] feature-major, ``G`` (K*n, P) the whitening of
    every phase (``components.dynamics.emission_whitening``), phase k in rows k*n .. k*n+n-1."""
    K, P = logc.shape[0], JT.shape[0]
    v = np.empty(CHUNK)
    acc = np.empty(CHUNK)
    for c0 in range(a, z, CHUNK):
        c1 = min(c0 + CHUNK, z)
        m = c1 - c0
        for k in range(K):
            acc[:m] = 0.0
            for i in range(k * n, k * n + n):
                g = G[i, 0]
                x = JT[0, c0:c1]
                for t in range(m):
                    v[t] = g * x[t]
                for p in range(1, P):
                    g = G[i, p]
                    x = JT[p, c0:c1]
                    for t in range(m):
                        v[t] += g * x[t]
                for t in range(m):
                    acc[t] += v[t] * v[t]
            out = log_E[c0:c1, k]
            for t in range(m):
                out[t] = logc[k] - 0.5 * acc[t]


@njit(**_JIT)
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
