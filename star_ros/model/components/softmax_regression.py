"""Weighted multinomial logistic regression: the M-step of every softmax component."""
from __future__ import annotations

from typing import Optional

import numpy as np

from scipy.linalg import cho_factor, cho_solve
from ..parallel import current, ordered_sum

__all__ = ['softmax_regression_objective', 'softmax_regression_hessian',
           'fit_softmax_regression', 'feature_products', 'newton_minimize',
           'SoftmaxRegressionTerms', 'hessian_moments', 'assemble_hessian']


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
    plus l2 I."""
    pj, pl = np.triu_indices(K)
    TK = np.empty((T.shape[0], K, K))
    TK[:, pj, pl] = T
    TK[:, pl, pj] = T
    iu = np.triu_indices(d)
    blocks = np.empty((d, d, K, K))
    blocks[iu] = TK
    blocks[iu[1], iu[0]] = TK
    H = blocks.transpose(2, 0, 3, 1).reshape(K * d, K * d)
    H[np.diag_indices_from(H)] += l2
    return H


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
                factor = cho_factor(H)
            except np.linalg.LinAlgError:
                break
            fresh = True
        step = cho_solve(factor, g)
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
    plan = current()
    if plan is not None and len(plan.blocks(Phi.shape[0])) > 1:
        terms = BlockedSoftmaxTerms(plan, Phi, L, prune, Phi2)   # the row blocks in threads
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
    """:class:`SoftmaxRegressionTerms` of all rows as the ordered sum of one per row block
    (each pruned on its own): the same ``value``/``hessian`` interface for
    ``newton_minimize``, the blocks evaluated by the plan's threads."""

    def __init__(self, plan, Phi, L, prune: float = 1e-12, Phi2=None):
        self.plan = plan
        self.K, self.d = L.shape[1], Phi.shape[1]

        def block(a, z):
            return SoftmaxRegressionTerms(Phi[a:z], L[a:z], prune,
                                          None if Phi2 is None else Phi2[a:z])
        self.parts = plan.map_rows(block, Phi.shape[0])
        self.n_rows = sum(t.n_rows for t in self.parts)
        self.weight = float(ordered_sum([t.weight for t in self.parts]))

    def _map(self, fn):
        return self.plan.team.map(fn, self.parts)

    def value(self, w):
        parts = self._map(lambda t: t.value(w))
        return ordered_sum([f for f, _ in parts]), ordered_sum([g for _, g in parts])

    def hessian(self, w):
        T = [m for m in self._map(lambda t: t.hessian_moments(w)) if m is not None]
        if not T:
            return np.zeros((w.size, w.size))
        return assemble_hessian(ordered_sum(T), self.K, self.d, 0.0)
