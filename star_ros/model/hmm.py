"""HMM inference on arrays only (dynamax-style): filter, smoother and Viterbi over
log-likelihood arrays in the packed layout of :mod:`star_ros.model.data`.

Inputs (N rows, S sequences; rows ``0..S-1`` are the t = 0 samples, rows ``S..N-1`` have a
predecessor ``batch.prev_index[row - S]``):

- ``log_E``  (N, K)       log p(s_{t+1} | s_t, a_t, rho_t = k)
- ``log_pi`` (S, K)       log p(rho_0 = k | s_0)            (rows in packed = sorted order)
- ``trans``  (N-S, K, K)  p(rho_t = j | rho_{t-1} = i, s_t)  for rows S..N-1, or (K, K) for
  a stationary matrix (probabilities for filter/smoother, logs for Viterbi).

The recursions run in probability space (emissions shifted by their row maximum before
exponentiation, the carried vector rescaled by 2^64 when it gets small), exact up to round-off
for any length; if a normalizer underflows to 0 (extreme parameters) they fall back to log
space, silently (no numpy warnings: the fallback is the intended path for such inputs).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .data import PackedBatch
from .numerics import logsumexp

__all__ = ['ForwardResult', 'Posterior', 'ViterbiResult', 'hmm_filter', 'hmm_smoother',
           'hmm_viterbi', 'forward', 'forward_log', 'posterior', 'viterbi', 'sequence_sums']


class ForwardResult:
    """The filter's result: ``alpha`` (N, K) filtered p(rho_t | s_0..s_{t+1}, a_0..a_t),
    ``log_likelihood`` (S,) per sequence in packed (sorted) order, and ``log_norm`` (N,)
    log p(s_{t+1} | s_0..s_t, a_0..a_t), computed on first access in the scaled path (its
    N logs are not part of the recursion)."""

    __slots__ = ('alpha', 'log_likelihood', '_log_norm', '_norm')

    def __init__(self, alpha, log_likelihood, log_norm=None, norm=None):
        self.alpha = alpha
        self.log_likelihood = log_likelihood
        self._log_norm = log_norm
        self._norm = norm                  # (2, N): the scaled path's normalizers, row maxima

    @property
    def log_norm(self) -> np.ndarray:
        if self._log_norm is None:
            self._log_norm = np.log(self._norm[0]) + self._norm[1]
        return self._log_norm


class Posterior(NamedTuple):
    gamma: np.ndarray           # (N, K)       p(rho_t | whole sequence)
    xi: np.ndarray              # (N-S, K, K)  p(rho_{t-1}=i, rho_t=j | whole sequence), rows S..N-1
    log_likelihood: np.ndarray  # (S,) packed order
    alpha: np.ndarray           # (N, K) filtered


def sequence_sums(batch: PackedBatch, per_row: np.ndarray) -> np.ndarray:
    """Sum a per-row quantity over each sequence -> (S,) in packed (sorted) order."""
    return np.bincount(batch.rank_index(), weights=per_row, minlength=batch.n_seq)


def forward_log(batch: PackedBatch, log_pi: np.ndarray, log_trans: np.ndarray,
                log_E: np.ndarray) -> ForwardResult:
    """Log-space forward recursion (reference and fallback). ``log_trans`` like ``trans``."""
    with np.errstate(divide='ignore', invalid='ignore', over='ignore', under='ignore'):
        return _forward_log(batch, log_pi, log_trans, log_E)


def _forward_log(batch, log_pi, log_trans, log_E) -> ForwardResult:
    S, N = batch.n_seq, batch.n_samples
    bs, off = batch.batch_sizes, batch.offsets
    la = np.empty_like(log_E)
    lnorm = np.empty(N)
    a0 = log_pi + log_E[:S]
    lnorm[:S] = logsumexp(a0, 1)
    la[:S] = a0 - lnorm[:S, None]
    const = log_trans.ndim == 2
    for t in range(1, bs.shape[0]):
        b, o, op = bs[t], off[t], off[t - 1]
        lt = log_trans if const else log_trans[o - S:o - S + b]
        a = logsumexp(la[op:op + b, :, None] + lt, 1) + log_E[o:o + b]
        lnorm[o:o + b] = logsumexp(a, 1)
        la[o:o + b] = a - lnorm[o:o + b, None]
    with np.errstate(invalid='ignore'):
        alpha = np.exp(la)
    return ForwardResult(alpha, sequence_sums(batch, lnorm), log_norm=lnorm)


_RECURSIONS: dict = {}


def _recursions(log_E: np.ndarray):
    """The compiled recursions for log_E's number of phases (numba: imported, and compiled or
    loaded from the cache, on first use)."""
    K = log_E.shape[1]
    rec = _RECURSIONS.get(K)
    if rec is None:
        from . import kernels
        rec = _RECURSIONS[K] = kernels.recursions(K)
    return rec


def _kernel_args(batch: PackedBatch, log_pi, trans, log_E) -> tuple:
    """The compiled recursions' arguments: the layout, C-contiguous float arrays (the arrays
    themselves when they are: one kernel signature) and ``trans`` as (M, K, K) with the flag
    for one stationary matrix."""
    trans = np.ascontiguousarray(trans, dtype=float)
    const = trans.ndim == 2
    return (batch.batch_sizes, batch.offsets, batch.lengths.shape[0],
            np.ascontiguousarray(log_pi, dtype=float), np.ascontiguousarray(log_E, dtype=float),
            trans[None] if const else trans, const)


def forward(batch: PackedBatch, log_pi: np.ndarray, trans: np.ndarray,
            log_E: np.ndarray) -> ForwardResult:
    """Filtered phase posteriors and log-likelihoods of a packed batch.

    ``trans`` holds probabilities (not logs): (N-S, K, K) or (K, K).
    """
    alpha, norm, ll, ok = _recursions(log_E).forward_scaled(
        *_kernel_args(batch, log_pi, trans, log_E))
    if not ok:
        with np.errstate(divide='ignore'):
            lt = np.log(trans)
        return forward_log(batch, log_pi, lt, log_E)
    return ForwardResult(alpha, ll, None, norm)


def _posterior_log(batch, log_trans, log_E, fwd: ForwardResult) -> Posterior:
    """Log-space forward-backward, from the log-space forward pass ``fwd``."""
    S = batch.n_seq
    bs, off = batch.batch_sizes, batch.offsets
    with np.errstate(divide='ignore'):
        la = np.log(fwd.alpha)
    lb = np.zeros_like(log_E)
    const = log_trans.ndim == 2
    for t in range(bs.shape[0] - 1, 0, -1):
        b, o, op = bs[t], off[t], off[t - 1]
        lt = log_trans if const else log_trans[o - S:o - S + b]
        v = log_E[o:o + b] + lb[o:o + b] - fwd.log_norm[o:o + b, None]
        lb[op:op + b] = logsumexp(lt + v[:, None, :], 2)
    lg = la + lb
    gamma = np.exp(lg - logsumexp(lg, 1)[:, None])
    pi_ = batch.prev_index
    lt = log_trans[None] if const else log_trans
    lx = (la[pi_][:, :, None] + lt + (log_E[S:] + lb[S:] - fwd.log_norm[S:, None])[:, None, :])
    xi = np.exp(lx)
    xi /= xi.sum((1, 2), keepdims=True)
    return Posterior(gamma, xi, fwd.log_likelihood, fwd.alpha)


def posterior(batch: PackedBatch, log_pi: np.ndarray, trans: np.ndarray,
              log_E: np.ndarray) -> Posterior:
    """Forward-backward: smoothed and pairwise marginals plus log-likelihoods.

    ``xi`` is the (N-S, K, K) view of a source-major (K, N-S, K) array, so that each source
    phase's block ``xi[:, i, :]`` is contiguous for the M-step.
    """
    gamma, xs, alpha, ll, ok = _recursions(log_E).posterior_scaled(
        *_kernel_args(batch, log_pi, trans, log_E))
    if not ok:          # a normalizer underflowed: the whole pass again in log space
        with np.errstate(divide='ignore', invalid='ignore', over='ignore', under='ignore'):
            lt = np.log(trans)
            return _posterior_log(batch, lt, log_E, forward_log(batch, log_pi, lt, log_E))
    return Posterior(gamma, xs.transpose(1, 0, 2), ll, alpha)


class ViterbiResult(NamedTuple):
    path: np.ndarray        # (N,) int, most probable phase of every row (packed layout)
    log_prob: np.ndarray    # (S,) log p(best path, s_1..s_T | s_0, a), packed (sorted) order


def viterbi(batch: PackedBatch, log_pi: np.ndarray, log_trans: np.ndarray,
            log_E: np.ndarray) -> ViterbiResult:
    """Most probable phase paths (max-product in log space)."""
    path, best = _recursions(log_E).viterbi_packed(
        *_kernel_args(batch, log_pi, log_trans, log_E))
    return ViterbiResult(path, best)


#: dynamax-style names
hmm_filter = forward
hmm_smoother = posterior
hmm_viterbi = viterbi
