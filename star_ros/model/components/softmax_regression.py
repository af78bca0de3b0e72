"""Weighted multinomial logistic regression: the M-step of every softmax component."""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..numerics import row_max

__all__ = ['softmax_regression_objective', 'softmax_regression_hessian',
           'fit_softmax_regression']


def softmax_regression_objective(w: np.ndarray, Phi: np.ndarray, L: np.ndarray, l2: float,
                                 r: Optional[np.ndarray] = None):
    """Negative weighted log-likelihood of a multinomial logistic regression plus L2.

    ``w`` flat (K*d,) = W (K, d) row-major; ``Phi`` (N, d) features; ``L`` (N, K) weights
    (soft counts, the E-step's pairwise marginals for one source phase); ``r`` optionally
    the precomputed row sums of L.  Returns ``(f, grad)`` with
    ``f = -sum_tj L_tj log softmax(W phi_t)_j + l2/2 |W|^2`` and the analytic gradient
    ``(P * r - L)^T Phi + l2 W`` (the paper's S(P - L), rows weighted by r_t = sum_j L_tj).
    """
    d = Phi.shape[1]
    K = L.shape[1]
    W = w.reshape(K, d)
    Z = Phi @ W.T
    Z -= row_max(Z)[:, None]
    E = np.exp(Z)
    se = E @ np.ones(K)
    Z -= np.log(se)[:, None]                       # log p
    f = -float(np.vdot(L, Z)) + 0.5 * l2 * float(np.dot(w, w))
    if r is None:
        r = L @ np.ones(K)
    E *= (r / se)[:, None]
    E -= L
    g = E.T @ Phi
    g += l2 * W
    return f, g.ravel()


def softmax_regression_hessian(w: np.ndarray, Phi: np.ndarray, L: np.ndarray, l2: float,
                               r: Optional[np.ndarray] = None) -> np.ndarray:
    """(K*d, K*d) Hessian of :func:`softmax_regression_objective`:
    block (j, l) = Phi^T diag(r (p_j delta_jl - p_j p_l)) Phi, plus l2 I."""
    d = Phi.shape[1]
    K = L.shape[1]
    Z = Phi @ w.reshape(K, d).T
    Z -= row_max(Z)[:, None]
    P = np.exp(Z)
    P /= (P @ np.ones(K))[:, None]
    if r is None:
        r = L @ np.ones(K)
    H = np.empty((K, d, K, d))
    for j in range(K):
        for l in range(j, K):
            c = -(r * P[:, j] * P[:, l])
            if j == l:
                c += r * P[:, j]
            B = (Phi.T * c) @ Phi
            H[j, :, l, :] = B
            H[l, :, j, :] = B.T
    H = H.reshape(K * d, K * d)
    H[np.diag_indices_from(H)] += l2
    return H


def fit_softmax_regression(Phi: np.ndarray, L: np.ndarray, W_init: np.ndarray, l2: float,
                           maxiter: int = 50, prune: float = 1e-12):
    """Maximize the weighted softmax log-likelihood -> W (K, d).

    L-BFGS (scipy) with the analytic gradient, warm-started at ``W_init`` and preconditioned
    by the Cholesky factor of the exact Hessian at the start (u = R w), which makes the
    problem nearly isotropic: a handful of iterations instead of tens.  Rows whose total
    weight is below ``prune`` are dropped (their contribution is below round-off).  Never
    returns a point worse than ``W_init``.
    """
    L = np.ascontiguousarray(L)
    r = L @ np.ones(L.shape[1])
    keep = r > prune
    if not keep.all():
        Phi, L, r = Phi[keep], L[keep], r[keep]
    w0 = np.asarray(W_init, dtype=float).ravel()
    if Phi.shape[0] == 0:
        return np.zeros_like(W_init) if l2 > 0 else np.array(W_init, dtype=float)
    f0, _ = softmax_regression_objective(w0, Phi, L, l2, r)
    # preconditioner: the Hessian at the start, from at most ~4000 rows (any SPD matrix is a
    # valid preconditioner; a subsample gives its shape at a fraction of the cost)
    N = Phi.shape[0]
    step = max(1, N // 4000)
    if step > 1:
        H = softmax_regression_hessian(w0, Phi[::step], L[::step], 0.0, r[::step])
        H *= r.sum() / r[::step].sum()
        H[np.diag_indices_from(H)] += l2
    else:
        H = softmax_regression_hessian(w0, Phi, L, l2, r)
    H[np.diag_indices_from(H)] += 1e-10 * max(1e-300, np.trace(H) / H.shape[0])
    try:
        R = np.linalg.cholesky(H).T                    # H = R^T R, R upper triangular
    except np.linalg.LinAlgError:
        R = np.diag(np.sqrt(np.maximum(np.diag(H), 1e-12)))
    Rinv = np.linalg.inv(R)

    def fun(u):
        f, g = softmax_regression_objective(Rinv @ u, Phi, L, l2, r)
        return f, Rinv.T @ g

    from scipy.optimize import minimize      # imported on first use: keeps `import` light
    res = minimize(fun, R @ w0, jac=True, method='L-BFGS-B',
                   options={'maxiter': maxiter, 'gtol': 1e-5, 'ftol': 1e-12})
    w = Rinv @ res.x
    if not np.all(np.isfinite(w)) or not (res.fun <= f0):
        return np.array(W_init, dtype=float)
    return w.reshape(W_init.shape)


