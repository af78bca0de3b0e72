"""StarParams: the named parameter arrays of a STAR or ARHMM model.

Shapes (K phases, n state dims, m action dims, d features):

=================  =============  ============================================================
``A``              (K, n, n)      dynamics  s' ~ N(A_k s + B_k a + c_k, Sigma_k)
``B``              (K, n, m)
``c``              (K, n)         zeros when the model has no offset
``Sigma``          (K, n, n)      symmetric positive definite
``W``              (K, K, d)      STAR only: p(rho_t=j | rho_{t-1}=i, s_t) = softmax_j(W[i, j] . phi~(s_t))
``W0``             (K, d)         STAR only: p(rho_0=j | s_0) = softmax_j(W0[j] . phi~(s_0))
``P``              (K, K)         ARHMM only: row-stochastic transition matrix
``pi``             (K,)           ARHMM only: initial phase probabilities
``feature_matrix`` (n, d)         raw features phi(s) = s @ feature_matrix + feature_offset
``feature_offset`` (d,)
``feature_mean``   (d,)           standardization: phi~(s) = (phi(s) - feature_mean) / feature_scale
``feature_scale``  (d,)           (the bias column has mean 0, scale 1)
=================  =============  ============================================================

``W`` and ``W0`` act on the *standardized* features phi~; :meth:`StarParams.raw_transition_weights`
converts them to weights on the raw features (same probabilities).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = ['StarParams']

_ARRAYS = ('A', 'B', 'c', 'Sigma', 'W', 'W0', 'P', 'pi',
           'feature_matrix', 'feature_offset', 'feature_mean', 'feature_scale')


def _arr(x):
    return None if x is None else np.array(x, dtype=float)


@dataclass(frozen=True, eq=False)
class StarParams:
    kind: str                 # 'star' | 'arhmm'
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    Sigma: np.ndarray
    W: Optional[np.ndarray]
    W0: Optional[np.ndarray]
    P: Optional[np.ndarray]
    pi: Optional[np.ndarray]
    feature_matrix: np.ndarray
    feature_offset: np.ndarray
    feature_mean: np.ndarray
    feature_scale: np.ndarray

    ARRAY_NAMES = _ARRAYS

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, *, A, B, Sigma, c=None, W=None, W0=None, P=None, pi=None,
               feature_matrix=None, feature_offset=None, feature_mean=None,
               feature_scale=None, features=None, kind=None) -> 'StarParams':
        """Build and validate parameters; missing pieces get neutral defaults.

        ``kind`` defaults to 'star' if ``W`` is given, else 'arhmm'.  ``features`` (a
        FeatureSpec) supplies ``feature_matrix``/``feature_offset``; without either, phi(s)=[s, 1].
        ``feature_mean``/``feature_scale`` default to 0/1 (weights on raw features).
        """
        A, B, Sigma = _arr(A), _arr(B), _arr(Sigma)
        if A.ndim != 3:
            raise ValueError(f'A must have shape (K, n, n), got {A.shape}')
        K, n = A.shape[0], A.shape[1]
        if c is None:
            c = np.zeros((K, n))
        if kind is None:
            kind = 'star' if W is not None else 'arhmm'
        if features is not None:
            feature_matrix, feature_offset = features.matrix, features.offset
        if feature_matrix is None:
            feature_matrix = np.hstack([np.eye(n), np.zeros((n, 1))])
            feature_offset = np.r_[np.zeros(n), 1.0]
        feature_matrix = _arr(feature_matrix)
        d = feature_matrix.shape[1]
        if feature_offset is None:
            feature_offset = np.zeros(d)
        if feature_mean is None:
            feature_mean = np.zeros(d)
        if feature_scale is None:
            feature_scale = np.ones(d)
        if kind == 'star':
            if W is None:
                W = np.zeros((K, K, d))
            if W0 is None:
                W0 = np.zeros((K, d))
            P = pi = None
        elif kind == 'arhmm':
            if P is None:
                P = np.full((K, K), 1.0 / K)
            if pi is None:
                pi = np.full(K, 1.0 / K)
            W = W0 = None
        else:
            raise ValueError(f"kind must be 'star' or 'arhmm', not {kind!r}")
        p = cls(kind, A, B, _arr(c), Sigma, _arr(W), _arr(W0), _arr(P), _arr(pi),
                feature_matrix, _arr(feature_offset), _arr(feature_mean), _arr(feature_scale))
        p.validate()
        return p

    def replace(self, **changes) -> 'StarParams':
        return dataclasses.replace(self, **changes)

    def copy(self) -> 'StarParams':
        return self.replace(**{k: (None if getattr(self, k) is None else getattr(self, k).copy())
                               for k in _ARRAYS})

    # ------------------------------------------------------------------ shapes
    @property
    def n_phases(self) -> int:
        return self.A.shape[0]

    @property
    def n_state(self) -> int:
        return self.A.shape[1]

    @property
    def n_action(self) -> int:
        return self.B.shape[2]

    @property
    def n_features(self) -> int:
        return self.feature_matrix.shape[1]

    @staticmethod
    def shapes_for(kind: str, K: int, n: int, m: int, d: int) -> dict:
        """Array name -> shape of a ``kind`` model (only the arrays that kind has)."""
        shapes = {'A': (K, n, n), 'B': (K, n, m), 'c': (K, n), 'Sigma': (K, n, n),
                  'feature_matrix': (n, d), 'feature_offset': (d,), 'feature_mean': (d,),
                  'feature_scale': (d,)}
        if kind == 'star':
            shapes.update(W=(K, K, d), W0=(K, d))
        else:
            shapes.update(P=(K, K), pi=(K,))
        return shapes

    def expected_shapes(self) -> dict:
        return self.shapes_for(self.kind, self.n_phases, self.n_state, self.n_action,
                               self.n_features)

    def validate(self) -> None:
        """Raise ValueError on wrong shapes, non-finite values or invalid probabilities."""
        if self.kind not in ('star', 'arhmm'):
            raise ValueError(f"kind must be 'star' or 'arhmm', not {self.kind!r}")
        if self.B.ndim != 3:
            raise ValueError(f'B must have shape (K, n, m), got {self.B.shape}')
        for name, shape in self.expected_shapes().items():
            arr = getattr(self, name)
            if arr is None:
                raise ValueError(f'{name} is required for a {self.kind} model')
            if arr.shape != shape:
                raise ValueError(f'{name} has shape {arr.shape}, expected {shape}')
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'{name} contains NaN or inf')
        if np.any(self.feature_scale <= 0):
            raise ValueError('feature_scale must be positive')
        sym = np.abs(self.Sigma - np.swapaxes(self.Sigma, 1, 2)).max()
        if sym > 1e-8 * max(1e-300, np.abs(self.Sigma).max()):
            raise ValueError('Sigma must be symmetric')
        try:
            np.linalg.cholesky(self.Sigma)
        except np.linalg.LinAlgError:
            raise ValueError('Sigma must be positive definite') from None
        if self.kind == 'arhmm':
            if np.any(self.P < 0) or np.any(np.abs(self.P.sum(1) - 1) > 1e-8):
                raise ValueError('P must be row-stochastic')
            if np.any(self.pi < 0) or abs(self.pi.sum() - 1) > 1e-8:
                raise ValueError('pi must be a probability vector')

    # ------------------------------------------------------------------ helpers
    def std_feature_map(self):
        """(M, o) with phi~(S) = S @ M + o (standardization folded in)."""
        M = self.feature_matrix / self.feature_scale
        o = (self.feature_offset - self.feature_mean) / self.feature_scale
        return M, o

    def raw_transition_weights(self):
        """(W_raw (K,K,d), W0_raw (K,d)) acting on raw phi(s); STAR only.

        w . phi~ = w . (phi - mu)/sc = (w/sc) . phi - (w/sc) . mu; the constant goes to the
        bias column (if the spec has one; otherwise it is returned as a separate column sum
        folded into nothing and the raw weights are only equivalent up to that constant).
        """
        if self.kind != 'star':
            raise ValueError('raw_transition_weights: only STAR models have transition weights')
        sc, mu = self.feature_scale, self.feature_mean
        bias = np.flatnonzero(np.all(self.feature_matrix == 0, axis=0) & (self.feature_offset != 0))
        out = []
        for w in (self.W, self.W0):
            wr = w / sc
            const = -(wr * mu).sum(-1)
            if bias.size:
                wr = wr.copy()
                wr[..., bias[0]] += const / self.feature_offset[bias[0]]
            out.append(wr)
        return tuple(out)

    def as_arhmm(self, trajectories=None) -> 'StarParams':
        """ARHMM parameters with the same dynamics (a fair common start, paper IV-A).

        With ``trajectories`` the transition matrix and initial vector are the STAR
        probabilities averaged over the data; without, they are the STAR probabilities at the
        mean feature vector (standardized features = 0, i.e. only the bias weights act).
        An ARHMM is returned unchanged.
        """
        if self.kind == 'arhmm':
            return self
        if trajectories is not None:
            from .data import as_trajectories, pack
            from .em import arhmm_params_from_star
            return arhmm_params_from_star(self, pack(as_trajectories(trajectories)))
        M, o = self.std_feature_map()
        phi0 = o - 0.0                       # phi~ at the mean: the bias column(s) only
        phi0 = np.where(np.all(self.feature_matrix == 0, axis=0), phi0, 0.0)

        def sm(z):
            z = np.exp(z - z.max(-1, keepdims=True))
            return z / z.sum(-1, keepdims=True)
        return StarParams.create(kind='arhmm', A=self.A.copy(), B=self.B.copy(), c=self.c.copy(),
                                 Sigma=self.Sigma.copy(), P=sm(self.W @ phi0), pi=sm(self.W0 @ phi0),
                                 feature_matrix=self.feature_matrix,
                                 feature_offset=self.feature_offset,
                                 feature_mean=self.feature_mean, feature_scale=self.feature_scale)

    def dynamics_matrix(self) -> np.ndarray:
        """(K, n, n+m+1): [A_k B_k c_k], the mean of s' is this times [s, a, 1]."""
        return np.concatenate([self.A, self.B, self.c[:, :, None]], axis=2)

    def arrays(self) -> dict:
        return {k: getattr(self, k) for k in _ARRAYS if getattr(self, k) is not None}

    def allclose(self, other: 'StarParams', **kw) -> bool:
        if self.kind != other.kind:
            return False
        a, b = self.arrays(), other.arrays()
        return a.keys() == b.keys() and all(
            a[k].shape == b[k].shape and np.allclose(a[k], b[k], **kw) for k in a)
