"""Weighted multinomial logistic regression: the M-step of every softmax component."""
from __future__ import annotations

import functools
from typing import Optional

import numpy as np

from scipy.linalg import cho_factor, cho_solve
from ..parallel import current, ordered_sum

__all__ = ['softmax_regression_objective', 'softmax_regression_hessian',
           'fit_softmax_regression', 'feature_products', 'newton_minimize',
           'SoftmaxRegressionTerms', 'BlockedSoftmaxTerms', 'hessian_moments',
           'assemble_hessian', 'shared_products']


def softmax_regression_objective(w: np.ndarray, Phi: np.ndarray, L: np.ndarray, l2: float,
                                 r: Optional[np.ndarray] = None):
    """Negative weighted log-likelihood of a multinomial logistic regression plus L2.

    ``w`` flat (K*d,) = W (K, d) row-major; ``Phi`` (N, d) features; ``L`` (N, K) weights
    (soft counts, the E-step's pairwise marginals for one source phase); ``r`` optionally
    the precomputed row sums of L.  Returns ``(f, grad)`` with
    ``f = -sum_tj L_tj log softmax(W phi_t)_j + l2/2 |W|^2`` and the analytic gradient
    ``(P * r - L)^T Phi + l2 W`` (the paper's S(P - L), rows weighted by r_t = sum_j L_tj).
    """
    if r is None:
        r = L @ np.ones(L.shape[1])
    f, g, _ = _objective_and_probs(w, Phi, L, l2, r)
    return f, g


def feature_products(Phi: np.ndarray) -> np.ndarray:
    """(N, d(d+1)/2) products phi_a phi_b (a <= b) of every row: with them every Hessian
    block of :func:`softmax_regression_hessian` is one matrix product (shared by all source
    phases and Newton iterations of an M-step)."""
    d = Phi.shape[1]
    iu = np.triu_indices(d)
    return np.ascontiguousarray(Phi[:, iu[0]] * Phi[:, iu[1]])


def softmax_regression_hessian(w: np.ndarray, Phi: np.ndarray, L: np.ndarray, l2: float,
                               r: Optional[np.ndarray] = None, P: Optional[np.ndarray] = None,
                               Phi2: Optional[np.ndarray] = None) -> np.ndarray:
    """(K*d, K*d) exact Hessian of :func:`softmax_regression_objective`:
    block (j, l) = Phi^T diag(r (p_j delta_jl - p_j p_l)) Phi, plus l2 I.

    The K(K+1)/2 distinct blocks come from one product ``Phi2^T C`` with ``Phi2`` the
    pairwise feature products (:func:`feature_products`) and ``C`` (N, K(K+1)/2) the row
    weights (one compiled pass); ``P`` (the softmax at ``w``) and ``Phi2`` may be given when
    already computed.
    """
    d = Phi.shape[1]
    K = L.shape[1]
    if r is None:
        r = L @ np.ones(K)
    if P is None:
        P = _objective_and_probs(w, Phi, L, 0.0, r)[2]
    if Phi2 is None:
        Phi2 = feature_products(Phi)
    return assemble_hessian(hessian_moments(P, r, Phi2), K, d, l2)


def hessian_moments(P: np.ndarray, r: np.ndarray, Phi2: np.ndarray) -> np.ndarray:
    """(d(d+1)/2, K(K+1)/2) the distinct entries of the softmax Hessian's distinct blocks
    (j <= l) as one product over the rows (sums over row blocks add up)."""
    # this order of the product runs ~2x faster than Phi2.T @ C on (N, 28) x (N, 6)
    return (_kernels().softmax_hessian_weights(P, r).T @ Phi2).T


def assemble_hessian(T: np.ndarray, K: int, d: int, l2: float) -> np.ndarray:
    """(K*d, K*d) the Hessian from :func:`hessian_moments` (block (l, j) = block (j, l)),
    plus l2 I: one gather from T."""
    H = np.take(T, _hessian_layout(K, d)).reshape(K * d, K * d)
    H[np.diag_indices_from(H)] += l2
    return H


@functools.lru_cache(maxsize=None)
def _hessian_layout(K: int, d: int) -> np.ndarray:
    """(K*d, K*d) flat indices into T (d(d+1)/2, K(K+1)/2) of every Hessian entry: entry
    (j d + a, l d + b) is T[pair (a, b), pair (j, l)], pairs unordered (triu_indices order)."""
    def pair_index(n):
        index = np.empty((n, n), dtype=np.intp)
        iu = np.triu_indices(n)
        index[iu] = index[iu[1], iu[0]] = np.arange(iu[0].size)
        return index
    ab, jl = pair_index(d), pair_index(K)
    Q = K * (K + 1) // 2
    layout = ab[None, :, None, :] * Q + jl[:, None, :, None]       # (j, a, l, b)
    layout.setflags(write=False)
    return layout.reshape(K * d, K * d)


class SoftmaxRegressionTerms:
    """The data terms (no penalty) of one weighted softmax regression on local rows: what
    :func:`newton_minimize` evaluates; a shard of a distributed fit holds one per regression.

    ``value(w)`` -> (f, g) of -sum_tj L_tj log softmax(W phi_t)_j, ``hessian(w)`` its exact
    Hessian at the ``w`` of the last ``value`` call (reuses that call's probabilities).
    Rows whose total weight is at most ``prune`` (their contribution is below round-off)
    are dropped when they are at least ``PRUNE_SHARE`` of the rows: copying the kept rows
    costs more than it saves otherwise (the posteriors of the benchmark's data leave 2-5 %
    of the rows below 1e-12, 10-14 % below 1e-8), and the rows kept then include them."""

    #: drop the negligible rows only when they are at least this share of all rows
    PRUNE_SHARE = 0.3

    def __init__(self, Phi, L, prune: float = 1e-12, Phi2=None):
        L = np.ascontiguousarray(L)
        r = L @ np.ones(L.shape[1])
        keep = r > prune
        if np.count_nonzero(keep) <= (1.0 - self.PRUNE_SHARE) * keep.shape[0]:
            Phi, L, r = Phi[keep], L[keep], r[keep]
            if Phi2 is not None:
                Phi2 = Phi2[keep]
        self.Phi, self.L, self.r = Phi, L, r
        self.Phi2 = Phi2
        self.n_rows = Phi.shape[0]
        self.weight = float(r.sum())
        self._P = None

    def value(self, w):
        if self.n_rows == 0:
            return 0.0, np.zeros_like(w)
        f, g, self._P = _objective_and_probs(w, self.Phi, self.L, 0.0, self.r)
        return f, g

    def hessian(self, w):
        if self.n_rows == 0:
            return np.zeros((w.size, w.size))
        if self.Phi2 is None:
            self.Phi2 = feature_products(self.Phi)
        return softmax_regression_hessian(w, self.Phi, self.L, 0.0, self.r, self._P, self.Phi2)

    def hessian_moments(self, w):
        """:func:`hessian_moments` at the ``w`` of the last ``value`` call (None without rows)."""
        if self.n_rows == 0:
            return None
        if self.Phi2 is None:
            self.Phi2 = feature_products(self.Phi)
        return hessian_moments(self._P, self.r, self.Phi2)


def newton_minimize(value, hessian, w0: np.ndarray, l2: float, weight: float,
                    maxiter: int = 50) -> np.ndarray:
    """Minimize a convex softmax-regression objective: data terms ``value(w) -> (f, g)`` and
    ``hessian(w)`` (at the last ``value``'s w) plus ``l2/2 |w|^2``; ``weight`` the total row
    weight (scales the jitter).  The one Newton iteration of the single-process and the
    distributed M-step (there ``value``/``hessian`` sum over shards).

    Newton's method with the exact Hessian and a backtracking (Armijo) line search: the
    objective is convex, so every accepted step decreases it.  A Hessian's Cholesky factor is
    reused while steps contract the Newton decrement 20-fold (a reuse costs one pass over the
    rows instead of a Hessian); otherwise, or after a shortened step, a fresh one is taken.
    Never returns a point worse than ``w0``.
    """
    def full(w):
        f, g = value(w)
        return f + 0.5 * l2 * float(w @ w), g + l2 * w

    w = np.array(w0, dtype=float).ravel()
    f, g = full(w)
    f_init, w_init = f, w.copy()
    jitter = 1e-10 * max(1.0, weight)
    factor, last_decrement = None, None
    for _ in range(maxiter):
        if factor is None:
            H = hessian(w)
            H[np.diag_indices_from(H)] += l2 + jitter   # l2 = 0: the softmax's flat direction
            try:
                factor = cho_factor(H, check_finite=False)
            except np.linalg.LinAlgError:
                break
            fresh = True
        step = cho_solve(factor, g, check_finite=False)
        decrement = float(g @ step)
        if not decrement > 1e-9 * max(1.0, abs(f)):
            break                  # converged (the Hessian changes little near the optimum)
        if not fresh and not (decrement < 0.05 * last_decrement):
            factor = None          # the reused Hessian no longer contracts fast: a fresh one
            continue
        t = 1.0
        for _ in range(40):
            w_new = w - t * step
            f_new, g_new = full(w_new)
            if f_new <= f - 1e-4 * t * decrement:
                break
            t *= 0.5
        else:
            break
        if t < 1.0:
            factor = None          # the quadratic model was poor here: refresh it
        w, f, g = w_new, f_new, g_new
        fresh, last_decrement = False, decrement
    if not (np.all(np.isfinite(w)) and f <= f_init):
        return w_init
    return w


def fit_softmax_regression(Phi: np.ndarray, L: np.ndarray, W_init: np.ndarray, l2: float,
                           maxiter: int = 50, prune: float = 1e-12,
                           Phi2: Optional[np.ndarray] = None):
    """Maximize the weighted softmax log-likelihood (minus the L2 penalty) -> W (K, d), by
    :func:`newton_minimize` on :class:`SoftmaxRegressionTerms` of the rows.  ``Phi2``
    (:func:`feature_products` of all rows) may be passed in to share it between calls."""
    plan = _blocked(Phi.shape[0])
    if plan is not None:
        terms = BlockedSoftmaxTerms(plan, Phi, L, prune)   # the row blocks in threads
    else:
        terms = SoftmaxRegressionTerms(Phi, L, prune, Phi2)
    if terms.n_rows == 0:
        return np.zeros_like(W_init) if l2 > 0 else np.array(W_init, dtype=float)
    w = newton_minimize(terms.value, terms.hessian, W_init, l2, terms.weight, maxiter)
    return w.reshape(np.shape(W_init))


def _kernels():
    from .. import rowkernels     # numba: imported (and compiled) on first use
    return rowkernels


def _objective_and_probs(w, Phi, L, l2, r):
    """(f, grad, softmax probabilities) of :func:`softmax_regression_objective` (the one
    implementation): the products with the features in BLAS, the exponentials in numpy, the
    per-row terms in one compiled pass."""
    d = Phi.shape[1]
    K = L.shape[1]
    k = _kernels()
    Z = Phi @ w.reshape(K, d).T
    k.shift_rows(Z)
    E = np.exp(Z)
    s = E @ np.ones(K)
    f, C = k.softmax_weighted_terms(Z, E, s, np.log(s), L, r)   # E becomes P
    g = C.T @ Phi
    g += l2 * w.reshape(K, d)
    return f + 0.5 * l2 * float(np.dot(w, w)), g.ravel(), E


class BlockedSoftmaxTerms:
    """:class:`SoftmaxRegressionTerms` of all rows as the ordered sum of one per row block,
    on feature-major rows (:mod:`star_ros.model.softmaxkernels`: one GIL-free call per
    thread and evaluation, each block's terms in one pass): the same ``value``/``hessian``
    interface for ``newton_minimize``.  Rows of negligible weight are dropped as there (when
    they are at least ``PRUNE_SHARE`` of all rows), each block keeping its own rows, so the
    blocks and every sum are the same for any thread count.  The arrays are the plan's work
    arrays (``EMPlan.buffer``): one instance per plan is in use at a time (the M-step's
    regressions run one after another)."""

    PRUNE_SHARE = SoftmaxRegressionTerms.PRUNE_SHARE

    def __init__(self, plan, Phi, L, prune: float = 1e-12):
        self.plan = plan
        N, K, d = Phi.shape[0], L.shape[1], Phi.shape[1]
        self.K, self.d = K, d
        k = _block_kernels()
        bounds = np.array([a for a, _ in plan.blocks(N)] + [N])
        PhiT = plan.feature_major(Phi)
        L = np.ascontiguousarray(L)
        buf = plan.buffer     # one regression at a time: the plan's work arrays are its own
        LT, r = buf('softmax LT', (K, N)), buf('softmax r', (N,))
        kept = buf('softmax kept', (len(bounds) - 1,), np.int64)
        plan.map_block_runs(lambda b0, b1: k.targets_blocks(L, bounds, b0, b1, prune, LT, r,
                                                            kept), bounds)
        if kept.sum() <= (1.0 - self.PRUNE_SHARE) * N:
            new = np.r_[0, np.cumsum(kept)]
            out = (buf('softmax PhiT kept', (d, new[-1])), buf('softmax LT kept', (K, new[-1])),
                   buf('softmax r kept', (new[-1],)))
            plan.map_block_runs(lambda b0, b1: k.compact_blocks(
                PhiT, LT, r, prune, bounds, new, b0, b1, *out), bounds)
            (PhiT, LT, r), bounds = out, new
        self.PhiT, self.LT, self.r, self.bounds = PhiT, LT, r, bounds
        self.n_rows = int(bounds[-1])
        self.weight = float(r.sum())
        B = len(bounds) - 1
        self.PT = buf('softmax PT', (K, self.n_rows))
        self._f, self._g = buf('softmax f', (B,)), buf('softmax g', (B, K, d))
        self._T = buf('softmax T', (B, d * (d + 1) // 2, K * (K + 1) // 2))

    def value(self, w):
        if self.n_rows == 0:
            return 0.0, np.zeros_like(w)
        W = np.ascontiguousarray(w.reshape(self.K, self.d))
        k = _block_kernels()
        self.plan.map_block_runs(lambda b0, b1: k.value_blocks(
            self.PhiT, self.LT, self.r, W, self.bounds, b0, b1, self.PT, self._f, self._g),
            self.bounds)
        return ordered_sum(list(self._f)), ordered_sum(list(self._g)).ravel()

    def hessian(self, w):
        if self.n_rows == 0:
            return np.zeros((w.size, w.size))
        k = _block_kernels()
        self.plan.map_block_runs(lambda b0, b1: k.hessian_blocks(
            self.PhiT, self.PT, self.r, self.bounds, b0, b1, self._T), self.bounds)
        return assemble_hessian(ordered_sum(list(self._T)), self.K, self.d, 0.0)


def _block_kernels():
    from .. import softmaxkernels     # numba: imported (and compiled) on first use
    return softmaxkernels


def _blocked(n_rows: int):
    """The plan whose threads evaluate a regression on ``n_rows`` rows by blocks, or None."""
    plan = current()
    return plan if plan is not None and len(plan.blocks(n_rows)) > 1 else None


def shared_products(Phi: np.ndarray, Phi2: Optional[np.ndarray] = None):
    """What the regressions of one M-step on the rows ``Phi`` share: their pairwise feature
    products (:func:`feature_products`, ``Phi2`` when already computed) on the one-piece
    path; None on the blocked path, whose kernels form them per chunk."""
    if _blocked(Phi.shape[0]) is not None:
        return None
    return feature_products(Phi) if Phi2 is None else Phi2
