"""Per-phase affine Gaussian dynamics: s' ~ N(A_k s + B_k a + c_k, Sigma_k).

The dynamics component owns the arrays ``A`` (K, n, n), ``B`` (K, n, m), ``c`` (K, n) and
``Sigma`` (K, n, n): their log-likelihoods (:func:`emission_log_likelihoods`), M-step (from
weighted second moments, so shards can be summed), prior (matrix-normal ridge), permutation
and parameter count.  ``mode='full'`` learns [A B (c)]; ``'b_only'`` keeps A fixed.
``groups`` (``dynamics_groups.py``) give groups of state rows their own mode and say whether
they switch with the phase, are shared by all phases, or are only observed (transition-only).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from ..data import PackedBatch
from ..numerics import cholesky_whitening, design
from .dynamics_groups import grouped_log_prior, solve_grouped
from ..parallel import current, ordered_sum

__all__ = ['GaussianDynamics', 'DynamicsData', 'DYNAMICS_ARRAYS', 'emission_log_likelihoods',
           'emission_regressors', 'emission_whitening', 'whitened_emissions', 'whitening',
           'dynamics_matrix']

DYNAMICS_ARRAYS = ('A', 'B', 'c', 'Sigma')


def dynamics_matrix(A, B, c) -> np.ndarray:
    """(K, n, n+m+1): [A_k B_k c_k], the mean of s' is this times [s, a, 1]."""
    return np.concatenate([A, B, c[:, :, None]], axis=2)


def whitening(A, B, c, Sigma):
    """(H (K*n, n), Q (K*n, n+m+1), logc (K,)) with L_k^{-1}(s' - mean_k) = H s'' - Q [s, a, 1]
    where s'' = s' - s and Q uses [A_k - I, B_k, c_k] (no cancellation for small steps)."""
    K, n = A.shape[0], A.shape[1]
    G = dynamics_matrix(A, B, c)
    G[:, :, :n] -= np.eye(n)
    Linv, logc = cholesky_whitening(Sigma)
    Q = np.einsum('kij,kjp->kip', Linv, G).reshape(K * n, -1)
    return Linv.reshape(K * n, n), Q, logc


def emission_log_likelihoods(params, states: np.ndarray, actions: np.ndarray,
                             next_states: np.ndarray, joint: Optional[np.ndarray] = None,
                             work: Optional[np.ndarray] = None) -> np.ndarray:
    """(N, K) log N(s_{t+1}; A_k s_t + B_k a_t + c_k, Sigma_k) for all samples and phases.

    ``params``: anything with ``A, B, c, Sigma``.  Optional precomputed inputs (EM reuses
    them every iteration): ``joint`` = :func:`emission_regressors` of the samples, ``work``
    an (N, K*n) scratch array.  One product gives every phase's whitened residuals, one
    compiled pass their squared norms.
    """
    if joint is None:
        joint = emission_regressors(states, actions, next_states)
    G, logc = emission_whitening(params)
    return whitened_emissions(joint, G, logc, params.A.shape[1], work)


def emission_whitening(params):
    """(G (K*n, 2n+m+1), logc (K,)): the whitened residuals of every phase are
    Z = :func:`emission_regressors` @ G.T, Z = H (s' - s) - Q [s, a, 1] (see :func:`whitening`)."""
    H, Q, logc = whitening(params.A, params.B, params.c, params.Sigma)
    return np.concatenate([H, -Q], axis=1), logc


def whitened_emissions(joint: np.ndarray, G: np.ndarray, logc: np.ndarray, n: int,
                       work: Optional[np.ndarray] = None) -> np.ndarray:
    """(N, K) log-densities of rows ``joint`` (N, 2n+m+1) under :func:`emission_whitening`
    (G, logc); ``work`` an optional (N, K*n) scratch array."""
    from .. import rowkernels     # numba: imported (and compiled) on first use
    Z = joint @ G.T if work is None else np.matmul(joint, G.T, out=work)
    return rowkernels.whitened_log_density(Z, logc.shape[0], n, logc)


def emission_regressors(states: np.ndarray, actions: np.ndarray,
                        next_states: np.ndarray) -> np.ndarray:
    """(N, 2n+m+1) [s' - s, s, a, 1]: what :func:`emission_log_likelihoods` multiplies."""
    return np.concatenate([next_states - states, design(states, actions)], axis=1)


# ============================================================================ dynamics
class DynamicsData(NamedTuple):
    """Regression view of a batch: Y = X D^T + noise for each phase."""
    X: np.ndarray          # (N, p) regressors: [s, a, (1)] ('full') or [a, (1)] ('b_only')
    Y: np.ndarray          # (N, n) targets: s' - s ('full') or s' - A s ('b_only')
    ridge: np.ndarray      # (p,) ridge per regressor column (lambda * mean square of column)
    floor: np.ndarray      # (n,) covariance floor (absolute, from the data scale)
    XY: np.ndarray         # (N, p+n) [X, Y] for the weighted sufficient statistics (column
                           # order: the moment products run ~1.5x faster on it)
    x_mean: np.ndarray     # (p,) centring of the regressors (0 for the bias, and without offset)
    x_scale: np.ndarray    # (p,) root mean square of each regressor column (1 for a zero column)
    XY_moment: np.ndarray  # (p+n, p+n) [X, Y]^T [X, Y], the unweighted moment (constant)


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
                 offset: bool = True, ridge: float = 1e-3, cov_floor: float = 1e-4,
                 groups: Optional[tuple] = None):
        if mode not in ('full', 'b_only'):
            raise ValueError(f"dynamics must be 'full' or 'b_only', not {mode!r}")
        self.mode = mode
        self.groups = tuple(groups) if groups else None
        if self.groups and A is not None and not np.allclose(A, np.eye(np.shape(A)[-1])):
            raise ValueError('dynamics_groups need A = identity on the b_only rows; give no A')
        self.A = None if A is None else np.array(A, dtype=float)
        self.offset = bool(offset)
        self.ridge = float(ridge)
        self.cov_floor = float(cov_floor)

    # ---------------------------------------------------------------- data
    @property
    def layout(self) -> str:
        """The regressors' layout: 'full' ([s, a, (1)]; also with groups, whose b_only rows
        use only the [a, (1)] columns) or 'b_only' ([a, (1)])."""
        return 'full' if self.groups else self.mode

    def switching_rows(self, n: int) -> np.ndarray:
        """State rows whose model depends on the phase (all rows without groups)."""
        if not self.groups:
            return np.arange(n)
        return np.array(sorted(r for g in self.groups if g.across == 'switching' for r in g.rows),
                        dtype=np.int64)

    def base_A(self, n: int, K: int) -> np.ndarray:
        """(K, n, n) the fixed part of A: identity for 'full', the given A for 'b_only'."""
        if self.layout == 'full' or self.A is None:
            return np.broadcast_to(np.eye(n), (K, n, n))
        A = self.A
        if A.ndim == 2:
            A = np.broadcast_to(A, (K, n, n))
        if A.shape != (K, n, n):
            raise ValueError(f'A must have shape ({n}, {n}) or ({K}, {n}, {n}), got {self.A.shape}')
        return A

    def regression_arrays(self, batch: PackedBatch, K: int):
        """(X, Y) uncentred: regressors [s, a, (1)] ('full') or [a, (1)], targets s' - A s."""
        n = batch.states.shape[1]
        A0 = self.base_A(n, K)
        if self.mode == 'b_only' and not np.allclose(A0, A0[0]):
            raise ValueError('b_only with phase-specific A is not supported; give one (n, n) A')
        S, Sa, Sn = batch.states, batch.actions, batch.next_states
        Y = Sn - S @ A0[0].T
        cols = ([S] if self.layout == 'full' else []) + [Sa]
        if self.offset:
            cols.append(np.ones((S.shape[0], 1)))
        return np.concatenate(cols, axis=1), Y

    @staticmethod
    def column_sums(X: np.ndarray, Y: np.ndarray, x_mean=None) -> dict:
        """Sums over rows that :meth:`scaling` needs (pass 1 without ``x_mean``, pass 2
        with it); sums of shards add up to the sums of their union."""
        if x_mean is None:
            return {'n': X.shape[0], 'x': X.sum(0), 'xx': (X * X).sum(0), 'yy': (Y * Y).sum(0)}
        Xc = X - x_mean
        return {'xc': (Xc * Xc).sum(0)}

    def scaling(self, first: dict, second=None):
        """(x_mean, const, ms, ys) from summed :meth:`column_sums`: the centring of the
        regressors, the regressors constant over the data, their mean squares after centring
        and the targets' mean squares.  Call with ``first`` only to get x_mean for pass 2."""
        N = max(first['n'], 1)
        p = first['x'].shape[0]
        x_mean = np.zeros(p)
        const = np.zeros(p, bool)
        if not self.offset:
            return x_mean, const, first['xx'] / N, first['yy'] / N
        # with an intercept, regress on centred regressors: translation invariant, and the
        # ridge scales with each regressor's variance, not with its mean (metres from an
        # arbitrary origin)
        x_mean[:-1] = first['x'][:-1] / N
        if second is None:
            return x_mean, None, None, None
        ms = second['xc'] / N
        ms[-1] = 1.0
        # A regressor that is constant over the data (a constant action, e.g. the push task's
        # push_dx = 0.01 in every step) is collinear with the offset: centred it is pure
        # round-off (~1e-17).  Left in, its ridge (scaled by that round-off's mean square)
        # vanishes, the normal equations become singular to working precision, the "M-step"
        # fits round-off and the objective decreases.  Its coefficient is not identifiable
        # beside the offset: the column is made exactly zero (coefficient 0).
        const[:-1] = np.sqrt(ms[:-1]) <= 1e-10 * np.sqrt(first['xx'][:-1] / N)
        ms[const] = 0.0
        return x_mean, const, ms, first['yy'] / N

    def prepare(self, batch: PackedBatch, K: int, scaling=None) -> DynamicsData:
        """The regression view of ``batch``; ``scaling`` = :meth:`scaling` of a larger data
        set (all shards) when the batch is one shard of it."""
        X, Y = self.regression_arrays(batch, K)
        if scaling is None:
            first = self.column_sums(X, Y)
            x_mean = self.scaling(first)[0]
            scaling = self.scaling(first, self.column_sums(X, Y, x_mean))
        return self.build(X, Y, scaling)

    def build(self, X: np.ndarray, Y: np.ndarray, scaling) -> DynamicsData:
        """DynamicsData of uncentred (X, Y) under ``scaling`` (X may have no rows: the
        regression constants alone, for a fit whose data live in shards)."""
        x_mean, const, ms, ys = scaling
        X = X.copy()
        if self.offset:
            X[:, :-1] -= x_mean[:-1]
            X[:, const] = 0.0
        ms = np.where(ms > 1e-300, ms, 1.0)
        ridge = self.ridge * ms
        ref = float(ys.mean())
        if not ref > 0:
            ref = 1.0
        ys = np.maximum(ys, 1e-6 * ref)
        XY = np.asfortranarray(np.concatenate([X, Y], axis=1))
        return DynamicsData(X, Y, ridge, self.cov_floor * ys, XY, x_mean, np.sqrt(ms),
                            XY.T @ XY)

    def moments(self, dd: DynamicsData, gamma: np.ndarray):
        """(M (K, p+n, p+n), wsum (K,)): the weighted second moments of [X, Y] per phase, the
        sufficient statistics of the dynamics M-step (sums over shards add up).

        ``gamma`` (N, K) with K > 1 is a posterior (rows sum to one, up to round-off): the
        moment of its largest phase is then the constant unweighted moment minus the others'
        (one product fewer; that phase has the most weight, so the least cancellation).  A
        single column (K = 1) is any weighting."""
        plan = current()
        if plan is not None and gamma.shape[0] == plan.n_rows:
            return blocked_moments(plan, dd, gamma)  # the row blocks in threads
        K = gamma.shape[1]
        q = dd.XY.shape[1]
        M = np.empty((K, q, q))
        wsum = gamma.sum(0)
        rest = int(np.argmax(wsum)) if K > 1 else -1
        for k in range(K):
            if k != rest:
                M[k] = self.weighted_moment(dd.XY, gamma[:, k])
        if rest >= 0:
            M[rest] = dd.XY_moment - M[np.arange(K) != rest].sum(0)
        return M, wsum

    @staticmethod
    def weighted_moment(XY: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(q, q) XY^T diag(w) XY, rows of negligible weight skipped when they are many
        (posteriors are peaked)."""
        keep = w > 1e-13
        if np.count_nonzero(keep) < 0.7 * w.shape[0]:
            XY, w = XY[keep], w[keep]
        return XY.T @ (XY * w[:, None])

    def m_step_from_moments(self, M, wsum, n: int, m: int, dd: DynamicsData) -> dict:
        """The dynamics M-step from summed :meth:`moments`."""
        if self.groups:
            D, Sig = self.solve_grouped(M, wsum, n, m, dd)
            out = self.to_params(D, n, m, dd)
            out['Sigma'] = Sig
            return out
        Ds, Sig = [], []
        for k in range(M.shape[0]):
            D, S = self.solve_moments(M[k], float(wsum[k]), dd)
            Ds.append(D)
            Sig.append(S)
        out = self.to_params(np.array(Ds), n, m, dd)
        out['Sigma'] = np.array(Sig)
        return out

    # ---------------------------------------------------------------- parameters <-> D
    def coefficients(self, params, dd: DynamicsData) -> np.ndarray:
        """(K, n, p) internal regression coefficients D of params (centred regressors)."""
        n = params.n_state
        blocks = []
        if self.layout == 'full':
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
        if self.layout == 'full':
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
        M, wsum = self.moments(dd, w[:, None])
        return self.solve_moments(M[0], float(wsum[0]), dd)

    def solve_grouped(self, M: np.ndarray, wsum: np.ndarray, n: int, m: int, dd: DynamicsData):
        """(D (K, n, p), Sigma (K, n, n)) group by group (``dynamics_groups.solve_grouped``)."""
        return solve_grouped(self.groups, M, wsum, n, m, dd, self.offset, self.floor_cov)

    def solve_moments(self, M: np.ndarray, wsum: float, dd: DynamicsData):
        """(D, Sigma) from the weighted second moments M = [X Y]^T diag(w) [X Y].

        The normal equations are solved with every regressor column scaled to unit root mean
        square (the ridge is then ``ridge`` pseudo-samples on every column): the same
        solution, but with a condition number bounded by the data instead of by the ratio
        of the columns' units (1e-9 m of a nearly fixed set-point beside a unit offset).
        """
        p = dd.X.shape[1]
        if self.groups:                 # one phase: every group from these moments
            n = M.shape[0] - p
            m = p - n - (1 if self.offset else 0)
            D, S = self.solve_grouped(M[None], np.array([wsum]), n, m, dd)
            return D[0], S[0]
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

    def m_step(self, params, dd: DynamicsData, gamma: np.ndarray) -> dict:
        M, wsum = self.moments(dd, gamma)
        return self.m_step_from_moments(M, wsum, params.n_state, params.n_action, dd)

    def log_prior(self, params, dd: DynamicsData) -> float:
        D = self.coefficients(params, dd)
        if self.groups:
            return grouped_log_prior(self.groups, D, params.Sigma, dd.ridge)
        tot = 0.0
        for k in range(params.n_phases):
            M = (D[k] * dd.ridge) @ D[k].T
            tot += -0.5 * float(np.trace(np.linalg.solve(params.Sigma[k], M)))
        return tot

    # ---------------------------------------------------------------- structure
    @staticmethod
    def permute(arrays: dict, perm) -> dict:
        """The dynamics arrays with phase ``perm[k]`` renamed to phase k."""
        return {k: np.ascontiguousarray(arrays[k][perm]) for k in DYNAMICS_ARRAYS}

    def n_free(self, K: int, n: int, m: int) -> int:
        """Free parameters: the learned coefficient blocks and the covariances."""
        if self.groups:
            total = 0
            for g in self.groups:
                r = len(g.rows)
                per = r * len(g.columns(n, m, self.offset)) + r * (r + 1) // 2
                total += K * per if g.across == 'switching' else per
            return total
        ncoef = (n if self.mode == 'full' else 0) + m + (1 if self.offset else 0)
        return K * (n * ncoef + n * (n + 1) // 2)

    @staticmethod
    def validate(arrays: dict) -> None:
        """Raise ValueError unless Sigma is symmetric positive definite."""
        Sigma = arrays['Sigma']
        sym = np.abs(Sigma - np.swapaxes(Sigma, 1, 2)).max()
        if sym > 1e-8 * max(1e-300, np.abs(Sigma).max()):
            raise ValueError('Sigma must be symmetric')
        try:
            np.linalg.cholesky(Sigma)
        except np.linalg.LinAlgError:
            raise ValueError('Sigma must be positive definite') from None


def blocked_moments(plan, dd, gamma: np.ndarray):
    """``GaussianDynamics.moments`` by row blocks: (M (K, q, q), wsum (K,)); the weighted
    moments of a thread's run of blocks in one GIL-free call (:mod:`..dynamicskernels`), on
    all rows (skipping negligible ones would cost a copy per block and phase)."""
    from .. import dynamicskernels   # numba: imported (and compiled) on first use
    K = gamma.shape[1]
    q = dd.XY.shape[1]
    # a product with ones: ~20x gamma.sum(0), which strides over the (N, K) rows
    wsum = ordered_sum(plan.map_rows(lambda a, z: np.ones(z - a) @ gamma[a:z], gamma.shape[0]))
    rest = int(np.argmax(wsum)) if K > 1 else -1
    phases = np.array([k for k in range(K) if k != rest], dtype=np.int64)
    bounds = np.array([a for a, _ in plan.rows] + [gamma.shape[0]])
    XYT = np.ascontiguousarray(dd.XY.T)        # free: XY is stored column-major
    parts = np.empty((len(bounds) - 1, len(phases), q, q))
    plan.map_block_runs(lambda b0, b1: dynamicskernels.weighted_moments_blocks(
        XYT, gamma, phases, bounds, b0, b1, parts), bounds)
    summed = ordered_sum(list(parts))
    M = np.empty((K, q, q))
    M[phases] = summed
    if rest >= 0:
        M[rest] = dd.XY_moment - summed.sum(0)
    return M, wsum
