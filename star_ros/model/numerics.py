"""Small numerical kernels shared by every part of the model (the only copies).

Softmax and log-softmax over a short last axis, log-sum-exp, the design matrix [s, a, 1] and
the Gaussian whitening of per-phase covariances.  No imports from the package.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['LOG2PI', 'row_max', 'row_sum', 'softmax', 'log_softmax', 'logsumexp', 'design',
           'cholesky_whitening', 'group_sum_matrix']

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
    """softmax over the last axis (a new array)."""
    z = z - row_max(z)[..., None]
    np.exp(z, out=z)
    z /= row_sum(z)[..., None]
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


def group_sum_matrix(K: int, n: int) -> np.ndarray:
    """(K*n, K) matrix M with (z**2) @ M = -1/2 |z_k|^2 per phase block of n whitened residuals."""
    return np.kron(np.eye(K), np.full((n, 1), -0.5))
