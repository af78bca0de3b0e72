"""Small numerical kernels shared by every part of the model (the only copies).

Softmax and log-softmax over a short last axis, log-sum-exp, the design matrix [s, a, 1] and
the Gaussian whitening of per-phase covariances.  No module-level imports from the package;
:func:`softmax` uses the compiled row kernels (``rowkernels``, a leaf module imported on first
use).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['LOG2PI', 'row_max', 'row_sum', 'softmax', 'log_softmax', 'logsumexp', 'design',
           'cholesky_whitening']

LOG2PI = math.log(2.0 * math.pi)


def row_max(Z: np.ndarray) -> np.ndarray:
    """Max over the (short) last axis; elementwise over slices beats numpy's reduce ~10x."""
    m = Z[..., 0].copy()
    for j in range(1, Z.shape[-1]):
        np.maximum(m, Z[..., j], out=m)
    return m


def row_sum(Z: np.ndarray) -> np.ndarray:
    """Sum over the (short) last axis as a matrix-vector product (BLAS)."""
    sh = Z.shape
    return (Z.reshape(-1, sh[-1]) @ np.ones(sh[-1])).reshape(sh[:-1])


def log_softmax(z: np.ndarray) -> np.ndarray:
    """log softmax over the last axis (a new array)."""
    z = z - row_max(z)[..., None]
    return z - np.log(row_sum(np.exp(z)))[..., None]


def softmax(z: np.ndarray) -> np.ndarray:
    """softmax over the last axis (a new array): the row shift and the normalization in
    compiled passes, the exponential in numpy's vectorized exp (2-3x numpy alone on the
    E-step's (N, K, K) transition logits)."""
    from . import rowkernels     # numba: imported (and compiled) on first use
    z = np.array(z, dtype=float, order='C')
    rows = z.reshape(-1, z.shape[-1])
    rowkernels.shift_rows(rows)
    np.exp(rows, out=rows)
    rowkernels.normalize_rows(rows)
    return z


def logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    """log sum exp along ``axis``; all -inf gives -inf without a warning."""
    m = a.max(axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide='ignore', under='ignore'):
        return (np.log(np.exp(a - m).sum(axis=axis, keepdims=True)) + m).squeeze(axis)


def design(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(N, n+m+1) regressors [s, a, 1]."""
    N = states.shape[0]
    return np.concatenate([states, actions, np.ones((N, 1))], axis=1)


def cholesky_whitening(Sigma: np.ndarray):
    """(Linv (K, n, n), logc (K,)): L_k^{-1} with Sigma_k = L_k L_k^T, and the Gaussian log
    normalizers -n/2 log 2 pi - log det L_k."""
    L = np.linalg.cholesky(Sigma)
    n = Sigma.shape[-1]
    logc = -0.5 * n * LOG2PI - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(1)
    return np.linalg.inv(L), logc
