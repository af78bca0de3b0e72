"""Pure inference functions of the STAR / ARHMM model (numpy only).

Conventions (see ``docs/architecture.md``): a trajectory with T transitions has states
``s_0..s_T`` and actions ``a_0..a_{T-1}``; phase ``rho_t`` governs ``s_t -> s_{t+1}``;
``p(rho_0 | s_0)`` is the initial model and ``p(rho_t | rho_{t-1}, s_t)`` (t >= 1) the
transition model.  Likelihoods are of ``s_1..s_T`` given ``s_0`` and the actions (p(s_0) and
the uniform p(a) are constants left out).

Batched functions work on the packed layout of :mod:`star_ros.model.data` (N rows, S
sequences; rows ``0..S-1`` are the t = 0 samples, rows ``S..N-1`` have a predecessor
``prev_index[row - S]``).  Shapes:

- ``log_E``  (N, K)       log p(s_{t+1} | s_t, a_t, rho_t = k)
- ``log_pi`` (S, K)       log p(rho_0 = k | s_0)            (rows in packed = sorted order)
- ``trans``  (N-S, K, K)  p(rho_t = j | rho_{t-1} = i, s_t)  for rows S..N-1, or (K, K) for
  a state-independent (ARHMM) matrix.

The recursions run in probability space with per-step normalization (emissions shifted by
their row maximum before exponentiation), which is exact up to round-off for any length;
if a normalizer underflows to 0 (extreme parameters) they fall back to log space.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np

from .data import PackedBatch
from .params import StarParams

__all__ = [
    'emission_log_likelihoods', 'initial_log_probs', 'transition_probs', 'transition_log_probs',
    'ForwardResult', 'Posterior', 'ViterbiResult', 'forward', 'backward', 'posterior', 'viterbi',
    'forward_log', 'sample_trajectories',
    'FilterState', 'FilterResult', 'filter_init', 'filter_step',
]

_LOG2PI = math.log(2.0 * math.pi)


# ============================================================================ model terms
def _design(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(N, n+m+1) regressors [s, a, 1]."""
    N = states.shape[0]
    return np.concatenate([states, actions, np.ones((N, 1))], axis=1)


def _rmax(Z: np.ndarray) -> np.ndarray:
    """Max over the (short) last axis; elementwise over slices beats numpy's reduce ~10x."""
    m = Z[..., 0].copy()
    for j in range(1, Z.shape[-1]):
        np.maximum(m, Z[..., j], out=m)
    return m


def _rsum(Z: np.ndarray) -> np.ndarray:
    """Sum over the (short) last axis as a matrix-vector product (BLAS)."""
    sh = Z.shape
    return (Z.reshape(-1, sh[-1]) @ np.ones(sh[-1])).reshape(sh[:-1])


def _cholesky_whitening(params: StarParams):
    """(Linv (K, n, n), logc (K,)): L_k^{-1} with Sigma_k = L_k L_k^T, and the Gaussian log
    normalizers -n/2 log 2 pi - log det L_k (shared by the batch and the online paths)."""
    L = np.linalg.cholesky(params.Sigma)
    logc = -0.5 * params.n_state * _LOG2PI - np.log(np.diagonal(L, axis1=1, axis2=2)).sum(1)
    return np.linalg.inv(L), logc


def _group_sum_matrix(K: int, n: int) -> np.ndarray:
    """(K*n, K) matrix M with (z**2) @ M = -1/2 |z_k|^2 per phase block of n whitened residuals."""
    return np.kron(np.eye(K), np.full((n, 1), -0.5))


def whitening(params: StarParams):
    """(H (K*n, n), Q (K*n, n+m+1), logc (K,)) with L_k^{-1}(s' - mean_k) = H s'' - Q [s, a, 1]
    where s'' = s' - s and Q uses [A_k - I, B_k, c_k] (no cancellation for small steps)."""
    K, n = params.n_phases, params.n_state
    G = params.dynamics_matrix().copy()
    G[:, :, :n] -= np.eye(n)
    Linv, logc = _cholesky_whitening(params)
    Q = np.einsum('kij,kjp->kip', Linv, G).reshape(K * n, -1)
    return Linv.reshape(K * n, n), Q, logc


def emission_log_likelihoods(params: StarParams, states: np.ndarray, actions: np.ndarray,
                             next_states: np.ndarray, X: Optional[np.ndarray] = None,
                             delta: Optional[np.ndarray] = None, work=None) -> np.ndarray:
    """(N, K) log N(s_{t+1}; A_k s_t + B_k a_t + c_k, Sigma_k) for all samples and phases.

    Optional precomputed inputs: ``X`` the design [s, a, 1] (N, n+m+1), ``delta`` = s' - s,
    ``work`` two (N, K*n) scratch arrays (saves page faults of fresh allocations in EM).
    """
    K, n = params.n_phases, params.n_state
    H, Q, logc = whitening(params)
    if X is None:
        X = _design(states, actions)
    if delta is None:
        delta = next_states - states
    if work is None:
        Z = delta @ H.T
        Z -= X @ Q.T                                               # (N, K*n) whitened residuals
    else:
        Z, Z2 = work
        np.matmul(delta, H.T, out=Z)
        np.matmul(X, Q.T, out=Z2)
        Z -= Z2
    Z *= Z
    out = Z @ _group_sum_matrix(K, n)                             # (N, K)
    out += logc
    return out


def _log_softmax(z: np.ndarray) -> np.ndarray:
    """log softmax over the last axis."""
    z = z - _rmax(z)[..., None]
    return z - np.log(_rsum(np.exp(z)))[..., None]


def _softmax(z: np.ndarray) -> np.ndarray:
    """softmax over the last axis (a new array)."""
    z = z - _rmax(z)[..., None]
    np.exp(z, out=z)
    z /= _rsum(z)[..., None]
    return z


def std_features(params: StarParams, states: np.ndarray) -> np.ndarray:
    """(N, d) standardized features phi~(s)."""
    M, o = params.std_feature_map()
    return states @ M + o


def initial_log_probs(params: StarParams, states0: np.ndarray) -> np.ndarray:
    """(S, K) log p(rho_0 = k | s_0) for a batch of initial states."""
    S = states0.shape[0]
    if params.kind == 'arhmm':
        with np.errstate(divide='ignore'):
            return np.broadcast_to(np.log(params.pi), (S, params.n_phases)).copy()
    return _log_softmax(std_features(params, states0) @ params.W0.T)


def _transition_logits(params: StarParams, states: np.ndarray) -> np.ndarray:
    """(N, K, K) logits W[i, j] . phi~(s) with the feature map folded into one product."""
    K = params.n_phases
    M, o = params.std_feature_map()
    Wf = params.W.reshape(K * K, -1)
    return (states @ (M @ Wf.T) + Wf @ o).reshape(-1, K, K)


def transition_log_probs(params: StarParams, states: np.ndarray) -> np.ndarray:
    """log p(rho_t = j | rho_{t-1} = i, s_t): (N, K, K) for STAR, (K, K) for ARHMM."""
    if params.kind == 'arhmm':
        with np.errstate(divide='ignore'):
            return np.log(params.P)
    return _log_softmax(_transition_logits(params, states))


def transition_probs(params: StarParams, states: np.ndarray) -> np.ndarray:
    """p(rho_t = j | rho_{t-1} = i, s_t): (N, K, K) for STAR, (K, K) for ARHMM."""
    if params.kind == 'arhmm':
        return params.P
    return _softmax(_transition_logits(params, states))


# ============================================================================ recursions
class ForwardResult(NamedTuple):
    alpha: np.ndarray           # (N, K) filtered p(rho_t | s_0..s_{t+1}, a_0..a_t)
    log_norm: np.ndarray        # (N,)  log p(s_{t+1} | s_0..s_t, a_0..a_t)
    log_likelihood: np.ndarray  # (S,)  per sequence, packed (sorted) order
    # internals reused by the backward pass (probability-space path only)
    E: Optional[np.ndarray] = None      # (N, K) exp(log_E - rowmax)
    scale: Optional[np.ndarray] = None  # (N,) normalizers of the scaled recursion


class Posterior(NamedTuple):
    gamma: np.ndarray           # (N, K)       p(rho_t | whole sequence)
    xi: np.ndarray              # (N-S, K, K)  p(rho_{t-1}=i, rho_t=j | whole sequence), rows S..N-1
    log_likelihood: np.ndarray  # (S,) packed order
    alpha: np.ndarray           # (N, K) filtered


def _seq_sums(batch: PackedBatch, per_row: np.ndarray) -> np.ndarray:
    """Sum a per-row quantity over each sequence -> (S,) in packed (sorted) order."""
    return np.bincount(batch.rank_index(), weights=per_row, minlength=batch.n_seq)


def _lse(a: np.ndarray, axis: int) -> np.ndarray:
    m = a.max(axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide='ignore'):
        return (np.log(np.exp(a - m).sum(axis=axis, keepdims=True)) + m).squeeze(axis)


def forward_log(batch: PackedBatch, log_pi: np.ndarray, log_trans: np.ndarray,
                log_E: np.ndarray) -> ForwardResult:
    """Log-space forward recursion (reference and fallback). ``log_trans`` like ``trans``."""
    S, N = batch.n_seq, batch.n_samples
    bs, off = batch.batch_sizes, batch.offsets
    la = np.empty_like(log_E)
    lnorm = np.empty(N)
    a0 = log_pi + log_E[:S]
    lnorm[:S] = _lse(a0, 1)
    la[:S] = a0 - lnorm[:S, None]
    const = log_trans.ndim == 2
    for t in range(1, bs.shape[0]):
        b, o, op = bs[t], off[t], off[t - 1]
        lt = log_trans if const else log_trans[o - S:o - S + b]
        a = _lse(la[op:op + b, :, None] + lt, 1) + log_E[o:o + b]
        lnorm[o:o + b] = _lse(a, 1)
        la[o:o + b] = a - lnorm[o:o + b, None]
    with np.errstate(invalid='ignore'):
        alpha = np.exp(la)
    return ForwardResult(alpha, lnorm, _seq_sums(batch, lnorm))


def forward(batch: PackedBatch, log_pi: np.ndarray, trans: np.ndarray,
            log_E: np.ndarray) -> ForwardResult:
    """Filtered phase posteriors and log-likelihoods of a packed batch.

    ``trans`` holds probabilities (not logs): (N-S, K, K) or (K, K).
    """
    S, N = batch.n_seq, batch.n_samples
    bs, off = batch.batch_sizes.tolist(), batch.offsets.tolist()
    m = _rmax(log_E)
    E = np.exp(log_E - m[:, None])
    alpha = np.empty_like(E)
    scale = np.empty(N)
    a0 = np.exp(log_pi) * E[:S]
    c = a0.sum(1)
    scale[:S] = c
    alpha[:S] = a0 / c[:, None]
    const = trans.ndim == 2
    einsum = np.einsum
    ones = np.ones(E.shape[1])
    matmul, divide = np.matmul, np.divide
    with np.errstate(divide='ignore', invalid='ignore'):
        for t in range(1, len(bs)):
            b = bs[t]
            o = off[t]
            op = off[t - 1]
            if const:
                a = alpha[op:op + b] @ trans
            else:
                a = einsum('bi,bij->bj', alpha[op:op + b], trans[o - S:o - S + b])
            a *= E[o:o + b]
            c = matmul(a, ones, out=scale[o:o + b])
            divide(a, c[:, None], out=alpha[o:o + b])
    if not np.all(scale > 0) or not np.all(np.isfinite(scale)):
        with np.errstate(divide='ignore'):
            lt = np.log(trans)
        return forward_log(batch, log_pi, lt, log_E)
    lnorm = np.log(scale) + m
    return ForwardResult(alpha, lnorm, _seq_sums(batch, lnorm), E, scale)


def backward(batch: PackedBatch, trans: np.ndarray, fwd: ForwardResult) -> np.ndarray:
    """(N, K) scaled backward messages beta~_t = p(s_{t+2..} | rho_t, ...) / p(s_{t+2..} | past)."""
    S = batch.n_seq
    bs, off = batch.batch_sizes.tolist(), batch.offsets.tolist()
    E, scale = fwd.E, fwd.scale
    beta = np.ones_like(E)
    const = trans.ndim == 2
    einsum, matmul = np.einsum, np.matmul
    transT = trans.T if const else None
    for t in range(len(bs) - 1, 0, -1):
        b = bs[t]
        o = off[t]
        op = off[t - 1]
        v = E[o:o + b] * beta[o:o + b]
        v /= scale[o:o + b, None]
        if const:
            matmul(v, transT, out=beta[op:op + b])
        else:
            einsum('bij,bj->bi', trans[o - S:o - S + b], v, out=beta[op:op + b])
    return beta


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
        lb[op:op + b] = _lse(lt + v[:, None, :], 2)
    lg = la + lb
    gamma = np.exp(lg - _lse(lg, 1)[:, None])
    pi_ = batch.prev_index
    lt = log_trans[None] if const else log_trans
    lx = (la[pi_][:, :, None] + lt + (log_E[S:] + lb[S:] - fwd.log_norm[S:, None])[:, None, :])
    xi = np.exp(lx)
    xi /= xi.sum((1, 2), keepdims=True)
    return Posterior(gamma, xi, fwd.log_likelihood, fwd.alpha)


def posterior(batch: PackedBatch, log_pi: np.ndarray, trans: np.ndarray,
              log_E: np.ndarray) -> Posterior:
    """Forward-backward: smoothed and pairwise marginals plus log-likelihoods."""
    S = batch.n_seq
    fwd = forward(batch, log_pi, trans, log_E)
    if fwd.E is None:   # forward() fell back to log space: continue there with its result
        with np.errstate(divide='ignore'):
            return _posterior_log(batch, np.log(trans), log_E, fwd)
    beta = backward(batch, trans, fwd)
    gamma = fwd.alpha * beta
    gamma /= _rsum(gamma)[:, None]
    v = fwd.E[S:] * beta[S:]
    v /= fwd.scale[S:, None]
    a_prev = fwd.alpha[batch.prev_index]
    # xi_t(i, j) = alpha_{t-1}(i) P_t(i, j) E_t(j) beta_t(j) / c_t: sums to 1 by construction.
    # Stored source-major (K, N-S, K) so that each source phase's block is contiguous for
    # the M-step; returned as the (N-S, K, K) view.
    K = v.shape[1]
    xs = np.empty((K, v.shape[0], K))
    for i in range(K):
        Pi = trans[i][None, :] if trans.ndim == 2 else trans[:, i, :]
        np.multiply(Pi, v, out=xs[i])
        xs[i] *= a_prev[:, i, None]
    xi = xs.transpose(1, 0, 2)
    return Posterior(gamma, xi, fwd.log_likelihood, fwd.alpha)


class ViterbiResult(NamedTuple):
    path: np.ndarray        # (N,) int, most probable phase of every row (packed layout)
    log_prob: np.ndarray    # (S,) log p(best path, s_1..s_T | s_0, a), packed (sorted) order


def viterbi(batch: PackedBatch, log_pi: np.ndarray, log_trans: np.ndarray,
            log_E: np.ndarray) -> ViterbiResult:
    """Most probable phase paths (max-product in log space)."""
    S, N = batch.n_seq, batch.n_samples
    bs, off = batch.batch_sizes, batch.offsets
    K = log_E.shape[1]
    delta = np.empty_like(log_E)
    bp = np.zeros((N, K), dtype=np.int64)
    delta[:S] = log_pi + log_E[:S]
    const = log_trans.ndim == 2
    for t in range(1, bs.shape[0]):
        b, o, op = bs[t], off[t], off[t - 1]
        lt = log_trans if const else log_trans[o - S:o - S + b]
        sc = delta[op:op + b, :, None] + lt
        arg = sc.argmax(1)
        bp[o:o + b] = arg
        delta[o:o + b] = np.take_along_axis(sc, arg[:, None, :], 1)[:, 0, :] + log_E[o:o + b]
    path = np.empty(N, dtype=np.int64)
    best = np.empty(S)
    Tmax = bs.shape[0]
    for t in range(Tmax - 1, -1, -1):
        b, o = bs[t], off[t]
        nb = bs[t + 1] if t + 1 < Tmax else 0
        # continuing sequences: follow the back-pointer of their successor
        if nb:
            on = off[t + 1]
            path[o:o + nb] = bp[on + np.arange(nb), path[on:on + nb]]
        if b > nb:   # sequences ending at t
            d = delta[o + nb:o + b]
            path[o + nb:o + b] = d.argmax(1)
            best[nb:b] = d.max(1)
    return ViterbiResult(path, best)


# ============================================================================ sampling
def sample_trajectories(params: StarParams, s0: np.ndarray, actions: np.ndarray,
                        n_samples: int, rng=None):
    """Sample phases and states forward from ``s0`` under a fixed action sequence.

    The paper's Fig. 4 protocol: ``rho_0 ~ p(rho_0 | s_0)``; for t = 0..T-1
    ``s_{t+1} ~ N(A s_t + B a_t + c, Sigma)`` in phase rho_t, then
    ``rho_{t+1} ~ p(rho_{t+1} | rho_t, s_{t+1})``.  Returns states (n_samples, T+1, n) and
    phases (n_samples, T).
    """
    rng = np.random.default_rng(rng)
    s0 = np.asarray(s0, dtype=float)
    actions = np.asarray(actions, dtype=float)
    if actions.ndim == 1:
        actions = actions[:, None]
    K, n = params.n_phases, params.n_state
    if s0.shape != (n,):
        raise ValueError(f'sample: s0 must have shape ({n},), got {s0.shape}')
    if actions.ndim != 2 or actions.shape[1] != params.n_action:
        raise ValueError(f'sample: actions must have shape (T, {params.n_action}), got {actions.shape}')
    if not (np.all(np.isfinite(s0)) and np.all(np.isfinite(actions))):
        raise ValueError('sample: s0/actions contain NaN or inf')
    T = actions.shape[0]
    Ns = int(n_samples)
    G = params.dynamics_matrix()                      # (K, n, p)
    L = np.linalg.cholesky(params.Sigma)              # (K, n, n)
    states = np.empty((Ns, T + 1, n))
    phases = np.empty((Ns, T), dtype=np.int64)
    states[:, 0] = s0
    s = np.broadcast_to(s0, (Ns, n)).copy()

    def draw(p):                                      # p (Ns, K) rows sum to 1
        u = rng.random((p.shape[0], 1))
        return np.minimum((np.cumsum(p, 1) < u).sum(1), K - 1)

    p0 = np.exp(initial_log_probs(params, s))
    rho = draw(p0)
    for t in range(T):
        phases[:, t] = rho
        x = _design(s, np.broadcast_to(actions[t], (Ns, params.n_action)))
        mean = np.einsum('sij,sj->si', G[rho], x)
        noise = np.einsum('sij,sj->si', L[rho], rng.standard_normal((Ns, n)))
        s = mean + noise
        states[:, t + 1] = s
        if t + 1 < T:
            P = transition_probs(params, s)
            prow = P[rho] if P.ndim == 2 else P[np.arange(Ns), rho]
            rho = draw(prow)
    return states, phases


# ============================================================================ online filter
class _FilterCache:
    """Parameters rearranged for one-message updates (built once per params object).

    One matrix ``big`` maps x = [s, a, 1] to everything a step needs:
    rows [0, Kn) predicted means G_k x; [Kn, 2Kn) their whitened versions L_k^{-1} G_k x
    (kept for the next step); [2Kn, 3Kn) L_k^{-1} s (whitened current state); STAR only:
    [3Kn, 3Kn+K^2) transition logits W phi~(s); [3Kn+K^2, 3Kn+K^2+K) initial logits.
    """

    __slots__ = ('params', 'K', 'n', 'm', 'big', 'logc', 'logc_max', 'Ssum', 'P', 'Pdiag',
                 'pi', 'Sig', 'star', 'ones', 'onesx', 'onesK', 'shapes', 'sl_mu', 'sl_wq',
                 'sl_h', 'sl_lg', 'sl_l0', 'sl_diag')

    def __init__(self, params: StarParams):
        K, n, m = params.n_phases, params.n_state, params.n_action
        self.params, self.K, self.n, self.m = params, K, n, m
        p = n + m + 1
        G = params.dynamics_matrix()                            # (K, n, p)
        Linv, logc = _cholesky_whitening(params)
        Q = np.einsum('kij,kjp->kip', Linv, G)
        Hx = np.zeros((K * n, p))
        Hx[:, :n] = Linv.reshape(K * n, n)
        blocks = [G.reshape(K * n, p), Q.reshape(K * n, p), Hx]
        M, o = params.std_feature_map()                          # phi~ = s @ M + o
        self.star = params.kind == 'star'
        if self.star:
            for Wr in (params.W.reshape(K * K, -1), params.W0):
                B = np.zeros((Wr.shape[0], p))
                B[:, :n] = Wr @ M.T
                B[:, -1] = Wr @ o
                blocks.append(B)
            self.P = self.Pdiag = self.pi = None
        else:
            self.P = params.P
            self.Pdiag = np.diagonal(params.P).copy()
            self.pi = params.pi
        self.big = np.ascontiguousarray(np.vstack(blocks))
        self.logc_max = float(logc.max())
        self.logc = logc - self.logc_max                        # <= 0: exp never overflows
        self.Ssum = _group_sum_matrix(K, n)
        self.Sig = params.Sigma.reshape(K, n * n)
        self.ones = np.ones(1)
        self.onesx = np.ones(p)
        self.onesK = np.ones(K)
        self.shapes = ((n,), (m,))
        Kn = K * n
        self.sl_mu, self.sl_wq, self.sl_h = slice(0, Kn), slice(Kn, 2 * Kn), slice(2 * Kn, 3 * Kn)
        self.sl_lg = slice(3 * Kn, 3 * Kn + K * K)
        self.sl_l0 = slice(3 * Kn + K * K, 3 * Kn + K * K + K)
        self.sl_diag = slice(None, None, K + 1)


class FilterState(NamedTuple):
    """Online filter state after ``step`` calls of :func:`filter_step`."""
    step: int                       # number of messages consumed so far
    prior: Optional[np.ndarray]     # (K,) p(rho_{step-1} | s_0..s_{step-1}, a_0..a_{step-2})
    whitened: Optional[np.ndarray]  # (K*n,) L_k^{-1} (predicted mean of s_step), internal
    cache: object                   # parameters rearranged for speed (internal)


class FilterResult:
    """Result of one :func:`filter_step` (read-only attributes).

    ``state``               the FilterState to pass to the next call
    ``phase_posterior``     (K,) p(rho_{k-1} | s_0..s_k, a_0..a_{k-1}); None at k = 0
    ``phase_prior``         (K,) p(rho_k | s_0..s_k, a_0..a_{k-1}): the phase of the next transition
    ``predicted_mean``      (n,) E[s_{k+1} | s_0..s_k, a_0..a_k] (phase mixture)
    ``predicted_cov``       (n, n) Cov[s_{k+1} | ...] of the mixture (computed on first access)
    ``switch_probability``  p(rho_k != rho_{k-1} | s_0..s_k, a_0..a_{k-1}); 0 at k = 0
    ``log_likelihood``      log p(s_k | s_0..s_{k-1}, a_0..a_{k-1}); 0 at k = 0
    """

    __slots__ = ('state', 'phase_posterior', 'phase_prior', 'predicted_mean',
                 'switch_probability', 'log_likelihood', '_mus', '_cov')

    def __init__(self, state, phase_posterior, phase_prior, predicted_mean, switch_probability,
                 log_likelihood, mus=None, cov=None):
        self.state = state
        self.phase_posterior = phase_posterior
        self.phase_prior = phase_prior
        self.predicted_mean = predicted_mean
        self.switch_probability = switch_probability
        self.log_likelihood = log_likelihood
        self._mus = mus
        self._cov = cov

    @property
    def predicted_cov(self) -> np.ndarray:
        if self._cov is None:
            c = self.state.cache
            w, mus = self.phase_prior, self._mus
            dm = mus - self.predicted_mean
            cov = (w @ c.Sig).reshape(c.n, c.n)
            cov += (dm.T * w) @ dm
            self._cov = cov
        return self._cov

    def _asdict(self) -> dict:
        return {k: getattr(self, k) for k in (
            'state', 'phase_posterior', 'phase_prior', 'predicted_mean', 'predicted_cov',
            'switch_probability', 'log_likelihood')}

    def __repr__(self) -> str:
        return (f'FilterResult(step={self.state.step}, phase_posterior={self.phase_posterior}, '
                f'switch_probability={self.switch_probability:.4g}, '
                f'log_likelihood={self.log_likelihood:.6g})')


def filter_init(params: StarParams) -> FilterState:
    """A fresh filter (start of an episode)."""
    return FilterState(0, None, None, _FilterCache(params))


_exp = np.exp
_concat = np.concatenate
_isfinite = math.isfinite
_mlog = math.log


def filter_step(params: StarParams, fs: FilterState, s_k, a_k) -> FilterResult:
    """Consume model step k (state ``s_k`` and the action ``a_k`` applied in it).

    For k >= 1 the posterior over rho_{k-1} equals row k-1 of the offline filter.  Raises
    ValueError on a wrong shape or a non-finite state/action (the state is not advanced).
    """
    c = fs.cache
    if c.params is not params:
        c = _FilterCache(params)
    s = np.asarray(s_k, dtype=float)
    a = np.asarray(a_k, dtype=float)
    if s.shape != c.shapes[0] or a.shape != c.shapes[1]:
        raise ValueError(f'filter_step: state must have shape ({c.n},) and action ({c.m},), '
                         f'got {s.shape} and {a.shape}')
    x = _concat((s, a, c.ones))
    if not _isfinite(x @ c.onesx):
        raise ValueError(f'filter_step: non-finite state or action at step {fs.step}')
    out = c.big @ x
    if fs.step == 0:
        post = None
        ll = 0.0
        switch = 0.0
        if c.star:
            z = out[c.sl_l0]
            z = _exp(z - z.max())
            prior = z / z.sum()
        else:
            prior = c.pi
    else:
        z = out[c.sl_h] - fs.whitened
        z *= z
        lk = z @ c.Ssum
        lk += c.logc                             # log N(s_k | phase) - logc_max  (<= 0)
        w = _exp(lk)
        w *= fs.prior
        tot = w @ c.onesK
        if tot > 1e-250:
            ll = c.logc_max + _mlog(tot)
        else:                                    # s_k is an extreme outlier: log space
            with np.errstate(divide='ignore'):
                lw = np.log(fs.prior) + lk
            mx = lw.max()
            w = _exp(lw - mx)
            tot = w.sum()
            ll = float(c.logc_max + mx + _mlog(tot))
        post = w / tot
        if c.star:
            Lg = out[c.sl_lg]
            E = _exp(Lg - Lg.max())                       # one shift for all rows ...
            Em = E.reshape(c.K, c.K)
            v = post / (Em @ c.onesK)
            prior = v @ Em
            switch = 1.0 - float(v @ E[c.sl_diag])
            if not _isfinite(switch):                     # ... unless a row underflowed
                Em = _softmax(Lg.reshape(c.K, c.K))
                prior = post @ Em
                switch = 1.0 - float(post @ Em.diagonal())
        else:
            prior = post @ c.P
            switch = 1.0 - float(post @ c.Pdiag)
    mus = out[c.sl_mu].reshape(c.K, c.n)
    return FilterResult(FilterState(fs.step + 1, prior, out[c.sl_wq], c), post, prior,
                        prior @ mus, switch, ll, mus)
