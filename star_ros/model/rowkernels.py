"""Compiled (numba) per-row passes: those of the M-step's weighted softmax regressions
(components/softmax_regression.py), the softmax's row shift and normalization
(numerics.softmax) and the Gaussian log-densities of the batch model terms
(components/dynamics.py).  Compiled on first use and cached on disk like ``kernels.py``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ['shift_rows', 'softmax_weighted_terms', 'softmax_hessian_weights', 'normalize_rows',
           'whitened_log_density']


# ============================================================================ softmax regression
# The M-step's weighted softmax regressions (components/softmax_regression.py): the products
# with the features stay in BLAS and the exponentials in numpy's vectorized exp (numba has no
# vectorized exp here); these kernels fuse the per-row work in between into single passes.

@njit(cache=True, nogil=True)
def shift_rows(Z):
    """Z -= its row maxima, in place (logits before the exponential)."""
    N, K = Z.shape
    for t in range(N):
        m = Z[t, 0]
        for j in range(1, K):
            if Z[t, j] > m:
                m = Z[t, j]
        for j in range(K):
            Z[t, j] -= m


@njit(cache=True, nogil=True)
def softmax_weighted_terms(Z, E, s, log_s, L, r):
    """One pass of the weighted softmax objective: on entry ``E = exp(Z)`` (Z row-shifted),
    ``s`` its row sums, ``log_s = log(s)``; on exit ``E`` holds the probabilities P.  Returns
    ``f = -sum_tj L_tj log P_tj`` and the gradient weights ``C = r P - L`` (N, K)."""
    N, K = Z.shape
    C = np.empty((N, K))
    f = 0.0
    for t in range(N):
        rt = r[t]
        f += rt * log_s[t]
        inv = 1.0 / s[t]
        for j in range(K):
            f -= L[t, j] * Z[t, j]
            p = E[t, j] * inv
            E[t, j] = p
            C[t, j] = rt * p - L[t, j]
    return f, C


@njit(cache=True, nogil=True)
def softmax_hessian_weights(P, r):
    """(N, K(K+1)/2) row weights of the softmax Hessian's distinct blocks (j <= l, row-major
    as numpy.triu_indices(K)): r_t (p_j delta_jl - p_j p_l)."""
    N, K = P.shape
    C = np.empty((N, K * (K + 1) // 2))
    for t in range(N):
        q = 0
        for j in range(K):
            rp = r[t] * P[t, j]
            C[t, q] = rp - rp * P[t, j]
            q += 1
            for l in range(j + 1, K):
                C[t, q] = -rp * P[t, l]
                q += 1
    return C


# ============================================================================ batch model terms
@njit(cache=True, nogil=True)
def normalize_rows(E):
    """E /= its row sums, in place (the last step of a softmax)."""
    N, K = E.shape
    for t in range(N):
        s = 0.0
        for j in range(K):
            s += E[t, j]
        inv = 1.0 / s
        for j in range(K):
            E[t, j] *= inv


@njit(cache=True, nogil=True)
def whitened_log_density(Z, K, n, logc):
    """(N, K) Gaussian log-densities logc_k - |z_k|^2 / 2 from the whitened residuals
    Z (N, K*n), phase k in columns k*n .. k*n+n-1."""
    N = Z.shape[0]
    out = np.empty((N, K))
    for t in range(N):
        for k in range(K):
            acc = 0.0
            for i in range(k * n, k * n + n):
                acc += Z[t, i] * Z[t, i]
            out[t, k] = logc[k] - 0.5 * acc
    return out
