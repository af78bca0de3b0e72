"""Model components: each has its log-probabilities, an M-step and the log-prior (penalty)
that its M-step maximizes together with the expected complete-data log-likelihood, so the
penalized objective  log p(data | theta) + sum of penalties  never decreases under EM.

- :class:`InitialSoftmax`     STAR   p(rho_0 = j | s_0) = softmax_j(W0[j] . phi~(s_0))
- :class:`InitialVector`      ARHMM  p(rho_0 = j) = pi_j
- :class:`TransitionsSoftmax` STAR   p(rho_t = j | rho_{t-1} = i, s_t) = softmax_j(W[i, j] . phi~(s_t))
- :class:`TransitionsMatrix`  ARHMM  p(rho_t = j | rho_{t-1} = i) = P_ij
- :class:`GaussianDynamics`   both   s' ~ N(A_k s + B_k a + c_k, Sigma_k), 'full' or 'b_only'
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from .data import PackedBatch
from .params import StarParams
from .inference import _rmax

__all__ = ['softmax_regression_objective', 'softmax_regression_hessian', 'fit_softmax_regression', 'InitialSoftmax',
           'InitialVector', 'TransitionsSoftmax', 'TransitionsMatrix', 'GaussianDynamics',
           'DynamicsData']


# ============================================================================ logistic regression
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
    Z -= _rmax(Z)[:, None]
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
    Z -= _rmax(Z)[:, None]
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


# ============================================================================ initial phase
class InitialSoftmax:
    """STAR initial-phase model; M-step: weighted softmax regression on phi~(s_0)."""

    def __init__(self, l2: float = 0.1):
        self.l2 = float(l2)

    def m_step(self, params: StarParams, phi0: np.ndarray, gamma0: np.ndarray) -> dict:
        W0 = fit_softmax_regression(phi0, gamma0, params.W0, self.l2)
        return {'W0': W0}

    def log_prior(self, params: StarParams) -> float:
        return -0.5 * self.l2 * float(np.sum(params.W0 ** 2))


class InitialVector:
    """ARHMM initial-phase vector; M-step: normalized counts + pseudo-count (Dirichlet MAP)."""

    def __init__(self, pseudocount: float = 1e-2):
        self.alpha = float(pseudocount)

    def m_step(self, params: StarParams, phi0, gamma0: np.ndarray) -> dict:
        cnt = gamma0.sum(0) + self.alpha
        return {'pi': cnt / cnt.sum()}

    def log_prior(self, params: StarParams) -> float:
        if self.alpha == 0:
            return 0.0
        return self.alpha * float(np.sum(np.log(params.pi)))


# ============================================================================ transitions
class TransitionsSoftmax:
    """STAR transitions; M-step: one weighted softmax regression per source phase."""

    def __init__(self, l2: float = 0.1, maxiter: int = 50):
        self.l2 = float(l2)
        self.maxiter = int(maxiter)

    def m_step(self, params: StarParams, phi: np.ndarray, xi: np.ndarray) -> dict:
        """``phi`` (N-S, d) standardized features of s_t for t >= 1, ``xi`` (N-S, K, K)."""
        K = params.n_phases
        W = np.empty_like(params.W)
        # xi from posterior() is a (N-S, K, K) view of a source-major (K, N-S, K) array, so
        # xi[:, i, :] is contiguous
        for i in range(K):
            W[i] = fit_softmax_regression(phi, xi[:, i, :], params.W[i], self.l2, self.maxiter)
        return {'W': W}

    def log_prior(self, params: StarParams) -> float:
        return -0.5 * self.l2 * float(np.sum(params.W ** 2))


class TransitionsMatrix:
    """ARHMM transitions; M-step: expected transition counts + pseudo-count."""

    def __init__(self, pseudocount: float = 1e-2):
        self.alpha = float(pseudocount)

    def m_step(self, params: StarParams, phi, xi: np.ndarray) -> dict:
        cnt = xi.sum(0) + self.alpha
        return {'P': cnt / cnt.sum(1, keepdims=True)}

    def log_prior(self, params: StarParams) -> float:
        if self.alpha == 0:
            return 0.0
        return self.alpha * float(np.sum(np.log(params.P)))


# ============================================================================ dynamics
class DynamicsData(NamedTuple):
    """Regression view of a batch: Y = X D^T + noise for each phase."""
    X: np.ndarray          # (N, p) regressors: [s, a, (1)] ('full') or [a, (1)] ('b_only')
    Y: np.ndarray          # (N, n) targets: s' - s ('full') or s' - A s ('b_only')
    ridge: np.ndarray      # (p,) ridge per regressor column (lambda * mean square of column)
    floor: np.ndarray      # (n,) covariance floor (absolute, from the data scale)
    XY: np.ndarray         # (N, p+n) [X, Y] for the weighted sufficient statistics
    x_mean: np.ndarray     # (p,) centring of the regressors (0 for the bias, and without offset)
    x_scale: np.ndarray    # (p,) root mean square of each regressor column (1 for a zero column)


class GaussianDynamics:
    """Per-phase affine Gaussian dynamics.

    ``mode='full'`` learns [A B (c)] and parametrizes A = I + D_s (ridge shrinks A towards the
    identity); ``mode='b_only'`` keeps A fixed (``A``, default identity) and learns [B (c)] on
    Y = s' - A s (the paper's setting).  The ridge is scaled per regressor column by its mean
    square (``ridge`` is in units of pseudo-samples) and is matrix-normal (penalty
    ``-1/2 tr(D Lambda D^T Sigma^-1)``), so the weighted least squares and covariance updates
    are exact joint maximizers.  The covariance floor is relative: ``Sigma_k >= diag(f)`` with
    ``f = cov_floor * mean((s' - A s)^2)`` per state dimension, enforced by eigenvalue clipping
    in the floor-whitened space (the exact constrained maximizer).
    """

    def __init__(self, mode: str = 'full', A: Optional[np.ndarray] = None,
                 offset: bool = True, ridge: float = 1e-3, cov_floor: float = 1e-4):
        if mode not in ('full', 'b_only'):
            raise ValueError(f"dynamics must be 'full' or 'b_only', not {mode!r}")
        self.mode = mode
        self.A = None if A is None else np.array(A, dtype=float)
        self.offset = bool(offset)
        self.ridge = float(ridge)
        self.cov_floor = float(cov_floor)

    # ---------------------------------------------------------------- data
    def base_A(self, n: int, K: int) -> np.ndarray:
        """(K, n, n) the fixed part of A: identity for 'full', the given A for 'b_only'."""
        if self.mode == 'full' or self.A is None:
            return np.broadcast_to(np.eye(n), (K, n, n))
        A = self.A
        if A.ndim == 2:
            A = np.broadcast_to(A, (K, n, n))
        if A.shape != (K, n, n):
            raise ValueError(f'A must have shape ({n}, {n}) or ({K}, {n}, {n}), got {self.A.shape}')
        return A

    def prepare(self, batch: PackedBatch, K: int) -> DynamicsData:
        n = batch.states.shape[1]
        A0 = self.base_A(n, K)
        if self.mode == 'b_only' and not np.allclose(A0, A0[0]):
            raise ValueError('b_only with phase-specific A is not supported; give one (n, n) A')
        A0 = A0[0]
        S, Sa, Sn = batch.states, batch.actions, batch.next_states
        Y = Sn - S @ A0.T
        cols = ([S] if self.mode == 'full' else []) + [Sa]
        if self.offset:
            cols.append(np.ones((S.shape[0], 1)))
        X = np.concatenate(cols, axis=1)
        x_mean = np.zeros(X.shape[1])
        if self.offset:
            # with an intercept, regress on centred regressors: translation invariant, and the
            # ridge scales with each regressor's variance, not with its mean (metres from an
            # arbitrary origin)
            raw_rms = np.sqrt(np.mean(X[:, :-1] ** 2, axis=0))
            x_mean[:-1] = X[:, :-1].mean(0)
            X[:, :-1] -= x_mean[:-1]
            # A regressor that is constant over the data (a constant action, e.g. the push
            # task's push_dx = 0.01 in every step) is collinear with the offset: centred it is
            # pure round-off (~1e-17).  Left in, its ridge (scaled by that round-off's mean
            # square) vanishes and the normal equations become singular to working precision,
            # so the "M-step" fits round-off and decreases the objective.  Its coefficient is
            # not identifiable beside the offset: make the column exactly zero (coefficient 0).
            const = np.sqrt(np.mean(X[:, :-1] ** 2, axis=0)) <= 1e-10 * raw_rms
            X[:, :-1][:, const] = 0.0
        ms = np.mean(X * X, axis=0)
        ms = np.where(ms > 1e-300, ms, 1.0)
        ridge = self.ridge * ms
        ys = np.mean(Y * Y, axis=0)
        ref = float(ys.mean())
        if not ref > 0:
            ref = 1.0
        ys = np.maximum(ys, 1e-6 * ref)
        return DynamicsData(X, Y, ridge, self.cov_floor * ys, np.concatenate([X, Y], axis=1),
                            x_mean, np.sqrt(ms))

    # ---------------------------------------------------------------- parameters <-> D
    def coefficients(self, params: StarParams, dd: DynamicsData) -> np.ndarray:
        """(K, n, p) internal regression coefficients D of params (centred regressors)."""
        n = params.n_state
        blocks = []
        if self.mode == 'full':
            blocks.append(params.A - np.eye(n))
        blocks.append(params.B)
        if self.offset:
            blocks.append(params.c[:, :, None])
        D = np.concatenate(blocks, axis=2)
        if self.offset:
            D[:, :, -1] += D[:, :, :-1] @ dd.x_mean[:-1]
        return D

    def to_params(self, D: np.ndarray, n: int, m: int, dd: DynamicsData) -> dict:
        K = D.shape[0]
        if self.offset:
            D = D.copy()
            D[:, :, -1] -= D[:, :, :-1] @ dd.x_mean[:-1]
        if self.mode == 'full':
            A = np.eye(n) + D[:, :, :n]
            B = D[:, :, n:n + m]
            rest = D[:, :, n + m:]
        else:
            A = np.array(self.base_A(n, K), dtype=float)
            B = D[:, :, :m]
            rest = D[:, :, m:]
        c = rest[:, :, 0].copy() if self.offset else np.zeros((K, n))
        return {'A': A, 'B': B.copy(), 'c': c}

    # ---------------------------------------------------------------- M-step
    def fit_phase(self, dd: DynamicsData, w: np.ndarray):
        """Weighted ridge regression + floored covariance for one phase -> (D (n,p), Sigma).

        From the weighted second moments of [X, Y]:  D = Syx (Sxx + Lambda)^-1 and the
        penalized scatter (R + D Lambda D^T) = Syy - D Syx^T.
        """
        p = dd.X.shape[1]
        keep = w > 1e-13                       # posteriors are peaked: skip negligible rows
        if np.count_nonzero(keep) < 0.7 * w.shape[0]:
            XY, w = dd.XY[keep], w[keep]
        else:
            XY = dd.XY
        M = (XY * w[:, None]).T @ XY
        return self.solve_moments(M, float(w.sum()), dd)

    def solve_moments(self, M: np.ndarray, wsum: float, dd: DynamicsData):
        """(D, Sigma) from the weighted second moments M = [X Y]^T diag(w) [X Y].

        The normal equations are solved with every regressor column scaled to unit root mean
        square (the ridge is then ``ridge`` pseudo-samples on every column): the same
        solution, but with a condition number bounded by the data instead of by the ratio
        of the columns' units (1e-9 m of a nearly fixed set-point beside a unit offset).
        """
        p = dd.X.shape[1]
        sc = dd.x_scale
        Sxx = M[:p, :p] / np.outer(sc, sc)
        Sxx[np.diag_indices(p)] += dd.ridge / (sc * sc)
        Syx = M[p:, :p] / sc
        try:
            from scipy.linalg import cho_factor, cho_solve
            D = cho_solve(cho_factor(Sxx), Syx.T).T / sc
        except np.linalg.LinAlgError:
            D = np.linalg.lstsq(Sxx, Syx.T, rcond=None)[0].T / sc
        C = (M[p:, p:] - D @ M[p:, :p].T) / max(wsum, 1e-300)
        return D, self.floor_cov(0.5 * (C + C.T), dd.floor)

    @staticmethod
    def floor_cov(C: np.ndarray, floor: np.ndarray) -> np.ndarray:
        """argmax over Sigma >= diag(floor) of the Gaussian likelihood with scatter C."""
        f = np.sqrt(floor)
        Cw = C / f[:, None] / f[None, :]
        lam, U = np.linalg.eigh(Cw)
        if lam.min() >= 1.0:
            return C
        lam = np.maximum(lam, 1.0)
        Sw = (U * lam) @ U.T
        S = Sw * f[:, None] * f[None, :]
        return 0.5 * (S + S.T)

    def m_step(self, params: StarParams, dd: DynamicsData, gamma: np.ndarray) -> dict:
        K, n, m = params.n_phases, params.n_state, params.n_action
        Ds, Sig = [], []
        for k in range(K):
            D, S = self.fit_phase(dd, gamma[:, k])
            Ds.append(D)
            Sig.append(S)
        out = self.to_params(np.array(Ds), n, m, dd)
        out['Sigma'] = np.array(Sig)
        return out

    def log_prior(self, params: StarParams, dd: DynamicsData) -> float:
        D = self.coefficients(params, dd)
        tot = 0.0
        for k in range(params.n_phases):
            M = (D[k] * dd.ridge) @ D[k].T
            tot += -0.5 * float(np.trace(np.linalg.solve(params.Sigma[k], M)))
        return tot
