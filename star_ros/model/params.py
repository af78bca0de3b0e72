"""StarParams: the named parameter arrays of a phase model.

Every model has the dynamics arrays and the feature map; the transition and initial-phase
components own the rest (their names come from the components, see ``components/base.py``):

=================  =============  ============================================================
``A``              (K, n, n)      dynamics  s' ~ N(A_k s + B_k a + c_k, Sigma_k)
``B``              (K, n, m)
``c``              (K, n)         zeros when the model has no offset
``Sigma``          (K, n, n)      symmetric positive definite
``W``              (K, K, d)      'star': p(rho_t=j | rho_{t-1}=i, s_t) = softmax_j(W[i, j] . phi~(s_t))
``W0``             (K, d)         'star', 'recurrent': p(rho_0=j | s_0) = softmax_j(W0[j] . phi~(s_0))
``P``              (K, K)         'arhmm': row-stochastic transition matrix
``pi``             (K,)           'arhmm': initial phase probabilities
``R``              (K, d)         'recurrent': p(rho_t=j | s_t) = softmax_j(R[j] . phi~(s_t))
``feature_matrix`` (n, p)         linear pre-map z = s @ feature_matrix + feature_offset
``feature_offset`` (p,)           (p = d and phi(s) = z when every feature is linear)
``feature_ops``    (d, 4) or None nonlinear features: phi_j is an operation on columns of z
                                  (:mod:`.featuremap`); not an array of the model file (the
                                  file's feature spec makes it)
``feature_mean``   (d,)           standardization: phi~(s) = (phi(s) - feature_mean) / feature_scale
``feature_scale``  (d,)           (the bias column has mean 0, scale 1)
=================  =============  ============================================================

``kind`` is the name of the transitions component ('star', 'arhmm', 'recurrent'); arrays a
kind does not have read as None (``params.P`` of a STAR model).  Weights act on the
*standardized* features; :meth:`StarParams.raw_transition_weights` converts them.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import NamedTuple, Optional

import numpy as np

from .components import DYNAMICS_ARRAYS, GaussianDynamics, initial_class, transitions_class
from .components import dynamics_matrix as _dynamics_matrix
from . import featuremap

__all__ = ['StarParams', 'RawTransitionWeights']

_FEATURE_ARRAYS = ('feature_matrix', 'feature_offset', 'feature_mean', 'feature_scale')


def _same_ops(a, b) -> bool:
    return (a is None) == (b is None) and (a is None or np.array_equal(a, b))


def _arr(x):
    return None if x is None else np.array(x, dtype=float)


class RawTransitionWeights(NamedTuple):
    """Logits on the raw features phi(s): ``W[i, j] . phi(s) + W_const[i, j]`` (and the same
    for the initial model); the constants are zero when folded into a bias column."""
    W: np.ndarray
    W0: np.ndarray
    W_const: np.ndarray
    W0_const: np.ndarray


@dataclass(frozen=True, eq=False)
class StarParams:
    kind: str                 # transitions component: 'star' | 'arhmm' | 'recurrent'
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    Sigma: np.ndarray
    feature_matrix: np.ndarray
    feature_offset: np.ndarray
    feature_mean: np.ndarray
    feature_scale: np.ndarray
    component_arrays: dict = field(default_factory=dict)   # transitions' and initial's arrays
    feature_ops: Optional[np.ndarray] = None   # (d, 4) int64; None: linear features

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, *, A, B, Sigma, c=None, feature_matrix=None, feature_offset=None,
               feature_mean=None, feature_scale=None, features=None, kind=None,
               feature_ops=None, **component_arrays) -> 'StarParams':
        """Build and validate parameters; missing pieces get neutral defaults.

        ``kind`` defaults to 'star' if ``W`` is given, else 'arhmm'.  The component arrays
        (``W``, ``W0``, ``P``, ``pi``, ``R``) are keywords; those of other kinds must be None.
        ``features`` (a FeatureSpec) supplies ``feature_matrix``/``feature_offset``/
        ``feature_ops``; without either, phi(s) = [s, 1].  ``feature_mean``/``feature_scale`` default to 0/1.
        """
        A, B, Sigma = _arr(A), _arr(B), _arr(Sigma)
        if A.ndim != 3:
            raise ValueError(f'A must have shape (K, n, n), got {A.shape}')
        K, n = A.shape[0], A.shape[1]
        if c is None:
            c = np.zeros((K, n))
        if kind is None:
            kind = 'star' if component_arrays.get('W') is not None else 'arhmm'
        trans = transitions_class(kind)()
        init = initial_class(trans.initial)()
        if features is not None:
            feature_matrix, feature_offset = features.matrix, features.offset
            feature_ops = features.ops
        if feature_matrix is None:
            feature_matrix = np.hstack([np.eye(n), np.zeros((n, 1))])
            feature_offset = np.r_[np.zeros(n), 1.0]
        feature_matrix = _arr(feature_matrix)
        if feature_ops is not None:
            feature_ops = np.array(feature_ops, dtype=np.int64)
            feature_ops.setflags(write=False)
        d = featuremap.n_outputs(feature_matrix, feature_ops)
        if feature_offset is None:
            feature_offset = np.zeros(feature_matrix.shape[1])
        feature_mean = np.zeros(d) if feature_mean is None else feature_mean
        feature_scale = np.ones(d) if feature_scale is None else feature_scale
        own = {**trans.shapes(K, d), **init.shapes(K, d)}
        arrays = {}
        for name, value in component_arrays.items():
            if value is None:
                continue
            if name not in own:
                raise ValueError(f'{name} is not a parameter of a {kind} model '
                                 f'(it has {sorted(own)})')
            arrays[name] = _arr(value)
        defaults = {**trans.default_arrays(K, d), **init.default_arrays(K, d)}
        for name in own:
            arrays.setdefault(name, defaults[name])
        p = cls(kind, A, B, _arr(c), Sigma, feature_matrix, _arr(feature_offset),
                _arr(feature_mean), _arr(feature_scale), arrays, feature_ops)
        p.validate()
        return p

    def replace(self, **changes) -> 'StarParams':
        """A copy with the named arrays (of any component) replaced."""
        comp = {k: changes.pop(k) for k in list(changes) if k in self.component_arrays}
        if comp:
            changes['component_arrays'] = {**self.component_arrays, **comp}
        return dataclasses.replace(self, **changes)

    def copy(self) -> 'StarParams':
        return StarParams(self.kind, **{k: getattr(self, k).copy()
                                        for k in DYNAMICS_ARRAYS + _FEATURE_ARRAYS},
                          component_arrays={k: v.copy() for k, v in self.component_arrays.items()},
                          feature_ops=self.feature_ops)

    # ------------------------------------------------------------------ components
    @property
    def transitions(self):
        """The transitions component (default hyperparameters: for inference)."""
        return transitions_class(self.kind)()

    @property
    def initial(self):
        """The initial-phase component (default hyperparameters: for inference)."""
        return initial_class(transitions_class(self.kind).initial)()

    def __getattr__(self, name):
        # component arrays read as attributes; those of other kinds as None
        if name in ('W', 'W0', 'P', 'pi', 'R'):
            return self.component_arrays.get(name)
        raise AttributeError(name)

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
        return featuremap.n_outputs(self.feature_matrix, self.feature_ops)

    @staticmethod
    def shapes_for(kind: str, K: int, n: int, m: int, d: int, p: Optional[int] = None) -> dict:
        """Array name -> shape of a ``kind`` model (only the arrays that kind has); ``p``:
        the pre-map width of nonlinear features (default d)."""
        trans = transitions_class(kind)
        p = d if p is None else p
        shapes = {'A': (K, n, n), 'B': (K, n, m), 'c': (K, n), 'Sigma': (K, n, n),
                  'feature_matrix': (n, p), 'feature_offset': (p,), 'feature_mean': (d,),
                  'feature_scale': (d,)}
        shapes.update(trans.shapes(K, d))
        shapes.update(initial_class(trans.initial).shapes(K, d))
        return shapes

    def expected_shapes(self) -> dict:
        return self.shapes_for(self.kind, self.n_phases, self.n_state, self.n_action,
                               self.n_features, self.feature_matrix.shape[1])

    def validate(self) -> None:
        """Raise ValueError on wrong shapes, non-finite values or invalid probabilities."""
        if self.B.ndim != 3:
            raise ValueError(f'B must have shape (K, n, m), got {self.B.shape}')
        arrays = self.arrays()
        for name, shape in self.expected_shapes().items():
            arr = arrays.get(name)
            if arr is None:
                raise ValueError(f'{name} is required for a {self.kind} model')
            if arr.shape != shape:
                raise ValueError(f'{name} has shape {arr.shape}, expected {shape}')
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'{name} contains NaN or inf')
        if self.feature_ops is not None:
            featuremap.check_ops(self.feature_ops, self.feature_matrix.shape[1])
        if np.any(self.feature_scale <= 0):
            raise ValueError('feature_scale must be positive')
        GaussianDynamics.validate(arrays)
        self.transitions.validate(self.component_arrays)
        self.initial.validate(self.component_arrays)

    # ------------------------------------------------------------------ helpers
    def std_feature_map(self):
        """(M, o) with phi~(S) = S @ M + o (standardization folded in); linear features
        only (nonlinear ones: :meth:`std_features`)."""
        if self.feature_ops is not None:
            raise ValueError('std_feature_map: the features are nonlinear; use std_features')
        M = self.feature_matrix / self.feature_scale
        o = (self.feature_offset - self.feature_mean) / self.feature_scale
        return M, o

    def std_features(self, states: np.ndarray) -> np.ndarray:
        """(N, d) standardized features phi~(s) of states (N, n)."""
        if self.feature_ops is None:      # one product, standardization folded in
            M, o = self.std_feature_map()
            return states @ M + o
        raw = featuremap.evaluate(states, self.feature_matrix, self.feature_offset,
                                  self.feature_ops)
        return (raw - self.feature_mean) / self.feature_scale

    def constant_features(self):
        """((d,) bool mask, (d,) raw values) of the constant (bias) features."""
        return featuremap.constant_outputs(self.feature_matrix, self.feature_offset,
                                           self.feature_ops)

    def permuted(self, perm) -> 'StarParams':
        """The same model with phase ``perm[k]`` renamed to phase k."""
        perm = np.asarray(perm)
        if sorted(perm.tolist()) != list(range(self.n_phases)):
            raise ValueError(f'permute_phases: {perm.tolist()} is not a permutation of '
                             f'0..{self.n_phases - 1}')
        upd = GaussianDynamics.permute(self.arrays(), perm)
        comp = {**self.transitions.permute(self.component_arrays, perm),
                **self.initial.permute(self.component_arrays, perm)}
        return dataclasses.replace(self, component_arrays=comp, **upd)

    def raw_transition_weights(self) -> RawTransitionWeights:
        """Logits on the raw features phi(s) giving the same probabilities (weight models).

        w . phi~ = w . (phi - mu)/sc = (w/sc) . phi - (w/sc) . mu: the constant goes to the
        bias column when the spec has one, else it is returned in ``W_const``/``W0_const``
        (so ``W . phi + W_const`` always equals the standardized logits).
        """
        W = self.transitions.logit_weights(self.component_arrays)
        W0 = self.component_arrays.get('W0')
        if W is None or W0 is None:
            raise ValueError(f'raw_transition_weights: a {self.kind} model has no transition '
                             'weights')
        sc, mu = self.feature_scale, self.feature_mean
        mask, values = self.constant_features()
        bias = np.flatnonzero(mask & (values != 0))
        out = []
        for w in (W, W0):
            wr = w / sc
            const = -(wr * mu).sum(-1)
            if bias.size:
                wr = wr.copy()
                wr[..., bias[0]] += const / values[bias[0]]
                const = np.zeros_like(const)
            out.append((wr, const))
        return RawTransitionWeights(out[0][0], out[1][0], out[0][1], out[1][1])

    def as_arhmm(self, trajectories=None) -> 'StarParams':
        """ARHMM parameters with the same dynamics (a fair common start, paper IV-A).

        With ``trajectories`` the transition matrix and initial vector are this model's
        probabilities averaged over the data (:meth:`arhmm_from_batch`); without, they are
        its probabilities at the mean feature vector (standardized features = 0: only the
        bias weights act).  An ARHMM is returned unchanged.
        """
        if self.kind == 'arhmm':
            return self
        if trajectories is not None:
            from .data import as_trajectories, pack
            return self.arhmm_from_batch(pack(as_trajectories(trajectories)))
        mask, values = self.constant_features()
        phi = np.where(mask, (values - self.feature_mean) / self.feature_scale, 0.0)[None]
        P = self.transitions.probs(self.component_arrays, phi)
        return self._arhmm(P[0] if P.ndim == 3 else P,
                           self.initial.probs(self.component_arrays, phi)[0])

    def arhmm_from_batch(self, batch) -> 'StarParams':
        """ARHMM with this model's transition and initial probabilities averaged over a
        packed batch (:mod:`star_ros.model.data`)."""
        S = batch.n_seq
        phi = self.std_features(batch.states)
        pi = self.initial.probs(self.component_arrays, phi[:S]).mean(0)
        if batch.n_samples == S:      # no transition samples: at the mean features
            return self.as_arhmm().replace(pi=pi / pi.sum())
        P = self.transitions.probs(self.component_arrays, phi[S:])
        return self._arhmm(P.mean(0) if P.ndim == 3 else P, pi)

    def _arhmm(self, P, pi) -> 'StarParams':
        return StarParams.create(kind='arhmm', A=self.A.copy(), B=self.B.copy(), c=self.c.copy(),
                                 Sigma=self.Sigma.copy(), P=P / P.sum(1, keepdims=True),
                                 pi=pi / pi.sum(), feature_matrix=self.feature_matrix,
                                 feature_offset=self.feature_offset, feature_ops=self.feature_ops,
                                 feature_mean=self.feature_mean, feature_scale=self.feature_scale)

    def dynamics_matrix(self) -> np.ndarray:
        """(K, n, n+m+1): [A_k B_k c_k], the mean of s' is this times [s, a, 1]."""
        return _dynamics_matrix(self.A, self.B, self.c)

    def arrays(self) -> dict:
        """All arrays by name (dynamics, features, then the components')."""
        out = {k: getattr(self, k) for k in DYNAMICS_ARRAYS + _FEATURE_ARRAYS}
        out.update(self.component_arrays)
        return out

    def allclose(self, other: 'StarParams', **kw) -> bool:
        if self.kind != other.kind or not _same_ops(self.feature_ops, other.feature_ops):
            return False
        a, b = self.arrays(), other.arrays()
        return a.keys() == b.keys() and all(
            a[k].shape == b[k].shape and np.allclose(a[k], b[k], **kw) for k in a)

