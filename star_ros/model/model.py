"""StarModel: the sklearn/hmmlearn-style estimator around the components, inference and EM."""
from __future__ import annotations

import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from . import inference as inf
from .components import (GaussianDynamics, InitialSoftmax, InitialVector, TransitionsMatrix,
                         TransitionsSoftmax)
from ._blas import blas_threads
from .data import as_trajectories, pack, _is_single
from .em import ConvergenceMonitor, EMProblem, arhmm_params_from_star, feature_scaling
from .features import FeatureSpec
from .params import StarParams

__all__ = ['StarModel', 'NotFittedError', 'permute_phases']


def permute_phases(p: StarParams, perm) -> StarParams:
    """Parameters with phase ``perm[k]`` renamed to phase k (same model)."""
    perm = np.asarray(perm)
    if sorted(perm.tolist()) != list(range(p.n_phases)):
        raise ValueError(f'permute_phases: {perm.tolist()} is not a permutation of 0..{p.n_phases - 1}')
    upd = {k: getattr(p, k)[perm] for k in ('A', 'B', 'c', 'Sigma')}
    if p.kind == 'star':
        upd['W'] = p.W[perm][:, perm]
        upd['W0'] = p.W0[perm]
    else:
        upd['P'] = p.P[perm][:, perm]
        upd['pi'] = p.pi[perm]
    return p.replace(**{k: np.ascontiguousarray(v) for k, v in upd.items()})


def _blas_limited(fn, import_optimize: bool = False):
    """Run a batch method with OpenBLAS limited to STAR_ROS_BLAS_THREADS (see _blas).

    ``import_optimize``: import scipy.optimize (L-BFGS-B) first, so that blas_threads finds
    and limits the OpenBLAS it loads too.
    """
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if import_optimize:
            import scipy.optimize  # noqa: F401
        with blas_threads():
            return fn(*args, **kwargs)
    return wrapper


def _blas_limited_fit(fn):
    """_blas_limited for the methods that run EM (and so L-BFGS-B)."""
    return _blas_limited(fn, import_optimize=True)


class NotFittedError(RuntimeError):
    """The model has no parameters yet (call fit or use StarModel.from_params)."""


class StarModel:
    """STAR (state-dependent transitions) or ARHMM phase model of manipulation trajectories.

    Parameters
    ----------
    n_phases : K.
    transitions : 'star' (softmax of phi(s), the paper's model) or 'arhmm' (a K x K matrix).
    dynamics : 'full' (learn [A B c]) or 'b_only' (A fixed: ``A``, default identity).
    A : the fixed A of 'b_only' ((n, n)).
    features : FeatureSpec of phi(s); default [s, 1].
    offset : learn the per-phase offset c_k (default: True for 'full', False for 'b_only').
    init : 'kmeans' (segment-and-regress, default) or 'random' (the paper's random B).
    init_params : StarParams to start EM from (overrides ``init``; use
        :meth:`arhmm_init_params` to give an ARHMM the same start as a STAR model).
    n_restarts : EM runs from different initializations; the best penalized objective wins.
    max_iter, tol : EM stops when the penalized objective gains < tol per transition.
    ridge : ridge of the dynamics regressions (pseudo-samples, scaled per regressor).
    cov_floor : covariance floor relative to the mean square of s' - A s per dimension.
    transition_l2 : L2 on the (standardized-feature) softmax weights (STAR).
    pseudocount : Dirichlet pseudo-count of the ARHMM transition matrix and initial vector.
    min_phase_weight : phases with fewer expected samples are re-seeded (reported in monitor_).
    random_state : seed / Generator.
    state_names, action_names, phase_names : carried into model files.
    """

    def __init__(self, n_phases: int = 3, transitions: str = 'star', dynamics: str = 'full',
                 A=None, features: Optional[FeatureSpec] = None, offset: Optional[bool] = None,
                 init: str = 'kmeans', init_params: Optional[StarParams] = None,
                 n_restarts: int = 1, max_iter: int = 200, tol: float = 1e-5,
                 ridge: float = 1e-3, cov_floor: float = 1e-4, transition_l2: float = 0.1,
                 pseudocount: float = 1e-2, min_phase_weight: float = 1.0,
                 random_state=None, state_names: Optional[Sequence[str]] = None,
                 action_names: Optional[Sequence[str]] = None,
                 phase_names: Optional[Sequence[str]] = None, phase_order: Optional[str] = 'time',
                 verbose: bool = False):
        if transitions not in ('star', 'arhmm'):
            raise ValueError(f"transitions must be 'star' or 'arhmm', not {transitions!r}")
        if dynamics not in ('full', 'b_only'):
            raise ValueError(f"dynamics must be 'full' or 'b_only', not {dynamics!r}")
        if init not in ('kmeans', 'random'):
            raise ValueError(f"init must be 'kmeans' or 'random', not {init!r}")
        if int(n_phases) < 1:
            raise ValueError('n_phases must be >= 1')
        self.n_phases = int(n_phases)
        self.transitions = transitions
        self.dynamics = dynamics
        self.A = None if A is None else np.array(A, dtype=float)
        self.features = features
        self.offset = (dynamics == 'full') if offset is None else bool(offset)
        self.init = init
        self.init_params = init_params
        self.n_restarts = int(n_restarts)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.ridge = float(ridge)
        self.cov_floor = float(cov_floor)
        self.transition_l2 = float(transition_l2)
        self.pseudocount = float(pseudocount)
        self.min_phase_weight = float(min_phase_weight)
        self.random_state = random_state
        self.state_names = None if state_names is None else list(state_names)
        self.action_names = None if action_names is None else list(action_names)
        self.phase_names = None if phase_names is None else list(phase_names)
        if phase_order not in ('time', None):
            raise ValueError(f"phase_order must be 'time' or None, not {phase_order!r}")
        self.phase_order = phase_order
        self.verbose = verbose
        self.metadata_: dict = {}

    # ================================================================= configuration
    def get_params(self) -> dict:
        """Constructor arguments (sklearn style)."""
        keys = ('n_phases', 'transitions', 'dynamics', 'A', 'features', 'offset', 'init',
                'init_params', 'n_restarts', 'max_iter', 'tol', 'ridge', 'cov_floor',
                'transition_l2', 'pseudocount', 'min_phase_weight', 'random_state',
                'state_names', 'action_names', 'phase_names', 'phase_order', 'verbose')
        return {k: getattr(self, k) for k in keys}

    def _components(self):
        dyn = GaussianDynamics(self.dynamics, self.A, self.offset, self.ridge, self.cov_floor)
        if self.transitions == 'star':
            return dyn, InitialSoftmax(self.transition_l2), TransitionsSoftmax(self.transition_l2)
        return dyn, InitialVector(self.pseudocount), TransitionsMatrix(self.pseudocount)

    def _feature_spec(self, n: int) -> FeatureSpec:
        if self.features is not None:
            if self.features.n_state != n:
                raise ValueError(f'features are declared over {self.features.n_state} state dims, '
                                 f'data has {n}')
            return self.features
        names = self.state_names if self.state_names and len(self.state_names) == n else n
        return FeatureSpec.all_states(names)

    def _problem(self, batch) -> EMProblem:
        n = batch.states.shape[1]
        spec = self._feature_spec(n)
        dyn, ini, tr = self._components()
        return EMProblem(batch, self.n_phases, self.transitions, dyn, ini, tr, spec.matrix,
                         spec.offset, spec.bias_mask, self.min_phase_weight)

    def _check_init_params(self, p: StarParams, n: int, m: int, spec: FeatureSpec) -> StarParams:
        if not isinstance(p, StarParams):
            raise TypeError('init_params must be a StarParams')
        if p.kind != self.transitions:
            raise ValueError(f'init_params are {p.kind} parameters but transitions={self.transitions!r}'
                             ' (use arhmm_init_params to convert STAR parameters)')
        if (p.n_phases, p.n_state, p.n_action, p.n_features) != (self.n_phases, n, m, spec.dim):
            raise ValueError(f'init_params have K={p.n_phases}, n={p.n_state}, m={p.n_action}, '
                             f'd={p.n_features}; expected K={self.n_phases}, n={n}, m={m}, d={spec.dim}')
        return p

    # ================================================================= fitting
    @_blas_limited_fit
    def initial_parameters(self, trajectories, random_state=None) -> StarParams:
        """The parameters EM would start from (``init``), without running EM."""
        trajs = as_trajectories(trajectories)
        batch = pack(trajs)
        prob = self._problem(batch)
        rng = np.random.default_rng(self.random_state if random_state is None else random_state)
        mean, scale = feature_scaling(prob.phi_raw, prob.bias_mask)
        return self._initialize(prob, trajs, rng, mean, scale)

    def arhmm_init_params(self, star_params: StarParams, trajectories) -> StarParams:
        """ARHMM start equivalent to ``star_params``: same dynamics, data-averaged transitions."""
        batch = pack(as_trajectories(trajectories))
        return arhmm_params_from_star(star_params, batch)

    @_blas_limited_fit
    def fit(self, trajectories, callback: Optional[Callable[[int, float], Any]] = None,
            init_params: Optional[StarParams] = None) -> 'StarModel':
        """Fit by EM.  ``callback(iteration, log_likelihood)`` is called once per E-step.

        ``init_params`` (or the constructor's) starts the first restart from given parameters;
        ``initial_params_`` holds the start of the winning restart afterwards.
        """
        if init_params is not None:
            self.init_params = init_params
        t0 = time.perf_counter()
        trajs = as_trajectories(trajectories)
        n, m = trajs[0][0].shape[1], trajs[0][1].shape[1]
        batch = pack(trajs)
        prob = self._problem(batch)
        spec = self._feature_spec(n)
        rng = np.random.default_rng(self.random_state)
        mean, scale = feature_scaling(prob.phi_raw, prob.bias_mask)
        best = None
        restarts = []
        for r in range(max(1, self.n_restarts)):
            if self.init_params is not None and r == 0:
                p0 = self._check_init_params(self.init_params, n, m, spec)
            else:
                p0 = self._initialize(prob, trajs, rng, mean, scale)
            params, mon = prob.run(p0, self.tol, self.max_iter, callback)
            mon.initial_params = p0
            restarts.append(mon.objective_history[-1])
            if self.verbose:
                print(f'[StarModel] restart {r}: objective {restarts[-1]:.6g} after {mon.n_iter} '
                      f'iterations (converged={mon.converged})')
            if best is None or mon.objective_history[-1] > best[1].objective_history[-1]:
                best = (params, mon, prob.last_posterior)
        params, mon, post = best
        if post is None:
            post, _ = prob.e_step(params)
        if self.phase_order == 'time' and self.n_phases > 1:
            perm = self._time_order(batch, post.gamma)
            params = permute_phases(params, perm)
            post = inf.Posterior(post.gamma[:, perm], post.xi[:, perm][:, :, perm],
                                 post.log_likelihood, post.alpha[:, perm])
        self.initial_params_ = mon.initial_params
        if self.features is None:
            self.features = spec
        self.params_ = params
        self.monitor_ = mon
        self.feature_spec_ = spec
        self.feature_scaling_ = (params.feature_mean.copy(), params.feature_scale.copy())
        self.n_state_, self.n_action_, self.n_features_ = n, m, spec.dim
        self._set_names(n, m)
        occ = post.gamma.sum(0)
        self.training_summary_ = {
            'n_trajectories': len(trajs), 'n_transitions': int(batch.n_samples),
            'log_likelihood': float(mon.history[-1]), 'objective': float(mon.objective_history[-1]),
            'n_iter': int(mon.n_iter), 'converged': bool(mon.converged),
            'restart_objectives': [float(x) for x in restarts],
            'phase_occupancy': (occ / occ.sum()).tolist(), 'reseeded': list(mon.reseeded),
            'init': 'init_params' if self.init_params is not None else self.init,
            'fit_seconds': time.perf_counter() - t0,
        }
        return self

    @staticmethod
    def _time_order(batch, gamma) -> np.ndarray:
        """Phases sorted by their mean relative time t / T within the trajectories."""
        t = batch.time_index().astype(float)
        T = batch.lengths[batch.order][batch.rank_index()].astype(float)
        u = (t + 0.5) / T
        occ = gamma.sum(0)
        mean_u = (gamma * u[:, None]).sum(0) / np.maximum(occ, 1e-300)
        return np.argsort(mean_u, kind='stable')

    #: the initialization runs on a random subset of at most this many transitions
    #: (whole trajectories); EM then uses all data
    init_max_samples = 20000

    def _initialize(self, prob: EMProblem, trajs, rng, mean, scale) -> StarParams:
        if prob.batch.n_samples > self.init_max_samples:
            order = rng.permutation(len(trajs))
            lens = np.array([trajs[i][1].shape[0] for i in order])
            k = int(np.searchsorted(np.cumsum(lens), self.init_max_samples)) + 1
            sub = self._problem(pack([trajs[i] for i in order[:k]]))
        else:
            sub = prob
        if self.init == 'random':
            return sub.init_random(rng, mean, scale)
        return sub.init_kmeans(rng, mean, scale)

    def _set_names(self, n: int, m: int) -> None:
        if self.state_names is None or len(self.state_names) != n:
            fs = getattr(self, 'feature_spec_', None)
            self.state_names = list(fs.state_names) if fs is not None and fs.n_state == n \
                else [f's{i}' for i in range(n)]
        if self.action_names is None or len(self.action_names) != m:
            self.action_names = [f'a{i}' for i in range(m)]
        if self.phase_names is None or len(self.phase_names) != self.n_phases:
            self.phase_names = [f'phase{k}' for k in range(self.n_phases)]

    @classmethod
    def from_params(cls, params: StarParams, features: Optional[FeatureSpec] = None,
                    transitions: Optional[str] = None, dynamics: Optional[str] = None,
                    **kwargs) -> 'StarModel':
        """A fitted model from given parameters (no data needed)."""
        params.validate()
        transitions = transitions or params.kind
        if transitions != params.kind:
            raise ValueError(f'params are {params.kind} parameters, transitions={transitions!r}')
        dynamics = dynamics or 'full'
        if features is None:
            names = kwargs.get('state_names')
            features = FeatureSpec.from_arrays(params.feature_matrix, params.feature_offset,
                                               names if names and len(names) == params.n_state else None)
        if not (np.array_equal(features.matrix, params.feature_matrix)
                and np.array_equal(features.offset, params.feature_offset)):
            raise ValueError('features do not match params.feature_matrix/feature_offset')
        A = kwargs.pop('A', None)
        if dynamics == 'b_only' and A is None:
            A = params.A[0]
            if not np.allclose(params.A, A):
                raise ValueError("b_only needs one A shared by all phases")
        offset = kwargs.pop('offset', None)
        if offset is None:
            offset = bool(np.any(params.c != 0)) or dynamics == 'full'
        model = cls(n_phases=params.n_phases, transitions=transitions, dynamics=dynamics, A=A,
                    features=features, offset=offset, **kwargs)
        model.params_ = params
        model.feature_spec_ = features
        model.feature_scaling_ = (params.feature_mean.copy(), params.feature_scale.copy())
        model.n_state_, model.n_action_, model.n_features_ = (params.n_state, params.n_action,
                                                              params.n_features)
        model.monitor_ = ConvergenceMonitor(model.tol, model.max_iter)
        model.training_summary_ = {}
        model._set_names(params.n_state, params.n_action)
        return model

    # ================================================================= inference
    def _check_fitted(self) -> StarParams:
        p = getattr(self, 'params_', None)
        if p is None:
            raise NotFittedError('this StarModel is not fitted; call fit() or from_params()')
        return p

    def _model_terms(self, trajectories, log_transitions: bool = False):
        """(batch, log_pi, trans, log_E) of validated trajectories, in the argument order of
        inf.forward / inf.posterior / inf.viterbi; ``log_transitions``: log trans (Viterbi)."""
        p = self._check_fitted()
        batch = pack(as_trajectories(trajectories, p.n_state, p.n_action))
        S = batch.n_seq
        log_pi = inf.initial_log_probs(p, batch.states[:S])
        trans = (inf.transition_log_probs if log_transitions else inf.transition_probs)(
            p, batch.states[S:])
        log_E = inf.emission_log_likelihoods(p, batch.states, batch.actions, batch.next_states)
        return batch, log_pi, trans, log_E

    @_blas_limited
    def log_likelihoods(self, trajectories) -> np.ndarray:
        """(S,) log p(s_1..s_T | s_0, a) per trajectory, input order."""
        batch, *terms = self._model_terms(trajectories)
        return inf.forward(batch, *terms).log_likelihood[batch.rank]

    def score(self, trajectories) -> float:
        """Total log-likelihood of the trajectories (sum over trajectories)."""
        return float(self.log_likelihoods(trajectories).sum())

    def _single_or_many(self, trajectories, fn):
        if _is_single(trajectories):
            return fn([trajectories])[0]
        return fn(trajectories)

    @_blas_limited
    def filter(self, trajectory):
        """(T, K) filtered p(rho_t | s_0..s_{t+1}, a_0..a_t) (a list in, a list out)."""
        def run(trajs):
            batch, *terms = self._model_terms(trajs)
            return batch.unpack(inf.forward(batch, *terms).alpha)
        return self._single_or_many(trajectory, run)

    @_blas_limited
    def predict_proba(self, trajectory):
        """(T, K) smoothed p(rho_t | s_0..s_T, a) (a list in, a list out)."""
        def run(trajs):
            batch, *terms = self._model_terms(trajs)
            return batch.unpack(inf.posterior(batch, *terms).gamma)
        return self._single_or_many(trajectory, run)

    @_blas_limited
    def posterior(self, trajectories):
        """Full forward-backward result on the packed batch: (batch, Posterior)."""
        batch, *terms = self._model_terms(trajectories)
        return batch, inf.posterior(batch, *terms)

    @_blas_limited
    def predict(self, trajectory):
        """(T,) Viterbi phase path (a list in, a list out)."""
        def run(trajs):
            batch, *terms = self._model_terms(trajs, log_transitions=True)
            return batch.unpack(inf.viterbi(batch, *terms).path)
        return self._single_or_many(trajectory, run)

    def sample(self, s0, actions, n_samples: int = 1, rng=None):
        """Sample ``n_samples`` trajectories forward from ``s0`` under ``actions`` (T, m).

        Returns (states (n_samples, T+1, n), phases (n_samples, T)).
        """
        return inf.sample_trajectories(self._check_fitted(), s0, actions, n_samples, rng)

    def filter_init(self) -> inf.FilterState:
        return inf.filter_init(self._check_fitted())

    def filter_step(self, fs: inf.FilterState, s_k, a_k) -> inf.FilterResult:
        return inf.filter_step(self.params_, fs, s_k, a_k)

    # ================================================================= model size
    def n_free_parameters(self) -> int:
        """Free parameters (for BIC): dynamics coefficients, covariances, transitions."""
        p = self._check_fitted()
        K, n, m, d = p.n_phases, p.n_state, p.n_action, p.n_features
        ncoef = (n if self.dynamics == 'full' else 0) + m + (1 if self.offset else 0)
        k = K * (n * ncoef + n * (n + 1) // 2)
        if p.kind == 'star':
            k += K * (K - 1) * d + (K - 1) * d
        else:
            k += K * (K - 1) + (K - 1)
        return k

    # ================================================================= merging
    @_blas_limited_fit
    def merge_phases(self, i: int, j: int, trajectories, max_iter: Optional[int] = None) -> 'StarModel':
        """Merge phases i and j into one (index min(i, j)); returns a new fitted model.

        The merged phase's responsibilities are the sum of i's and j's under the current
        model; one M-step gives the merged parameters, then EM continues (``max_iter``,
        default the model's).  The new model's ``merge_report_`` describes the merge.
        """
        from .selection import bic
        p = self._check_fitted()
        K = p.n_phases
        if not (0 <= i < K and 0 <= j < K and i != j):
            raise ValueError(f'merge_phases: need two distinct phases in 0..{K - 1}, got {i}, {j}')
        keep, drop = min(i, j), max(i, j)
        batch, post = self.posterior(trajectories)
        ll_before = float(post.log_likelihood.sum())
        bic_before = bic(self, trajectories)
        idx = [k for k in range(K) if k != drop]
        gamma = post.gamma.copy()
        gamma[:, keep] += gamma[:, drop]
        gamma = gamma[:, idx]
        xi = post.xi.copy()
        xi[:, keep, :] += xi[:, drop, :]
        xi[:, :, keep] += xi[:, :, drop]
        xi = xi[:, idx][:, :, idx]
        kw = self.get_params()
        kw.update(n_phases=K - 1, init_params=None,
                  phase_names=[self.phase_names[k] if k != keep else
                               f'{self.phase_names[keep]}+{self.phase_names[drop]}' for k in idx]
                  if self.phase_names else None)
        if max_iter is not None:
            kw['max_iter'] = int(max_iter)
        new = StarModel(**kw)
        new.features = self.feature_spec_
        prob = new._problem(batch)
        sub = {name: getattr(p, name) for name in ('A', 'B', 'c', 'Sigma')}
        sub = {k: v[idx] for k, v in sub.items()}
        if p.kind == 'star':
            sub['W'] = p.W[idx][:, idx]
            sub['W0'] = p.W0[idx]
        else:
            P = p.P[idx][:, idx]
            sub['P'] = P / P.sum(1, keepdims=True)
            sub['pi'] = p.pi[idx] / p.pi[idx].sum()
        start = p.replace(**sub)
        start = prob.m_step(start, inf.Posterior(gamma, xi, post.log_likelihood, post.alpha))
        params, mon = prob.run(start, new.tol, new.max_iter)
        new.params_ = params
        new.monitor_ = mon
        new.feature_spec_ = self.feature_spec_
        new.feature_scaling_ = (params.feature_mean.copy(), params.feature_scale.copy())
        new.n_state_, new.n_action_, new.n_features_ = self.n_state_, self.n_action_, self.n_features_
        new.state_names, new.action_names = list(self.state_names), list(self.action_names)
        new._set_names(self.n_state_, self.n_action_)
        new.training_summary_ = dict(getattr(self, 'training_summary_', {}))
        new.training_summary_.update(log_likelihood=float(mon.history[-1]), n_iter=mon.n_iter,
                                     converged=mon.converged, merged=[int(keep), int(drop)])
        bic_after = bic(new, trajectories)
        new.merge_report_ = {
            'merged': [int(keep), int(drop)], 'new_phase': int(keep),
            'phase_map': {int(k): (int(idx.index(k)) if k in idx else int(keep)) for k in range(K)},
            'log_likelihood_before': ll_before, 'log_likelihood_after': float(mon.history[-1]),
            'bic_before': float(bic_before), 'bic_after': float(bic_after),
            'n_iter': int(mon.n_iter), 'phase_names': list(new.phase_names),
        }
        new.training_summary_['merge_report'] = new.merge_report_
        return new
