"""StarModel: the sklearn/hmmlearn-style estimator around the components, inference and EM.

StarModel is composed, not mixed in: it owns its configuration, a
:class:`~star_ros.model.configuration.ModelConfiguration` built from the constructor
arguments (``self._config``), and answers its queries with the plain functions of
``queries.py`` applied to its fitted parameters.  Its own state is the fitted attributes
(ending in ``_``).  So one call reads top to bottom: ``model.predict(x)`` is
``queries.predict(model.check_fitted(), x)``; ``model.em_problem(batch)`` is
``model._config.em_problem(batch, fitted state names)``.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from . import hmm, queries
from . import inference as inf
from .configuration import PARAM_NAMES, ModelConfiguration, checked_names
from .data import as_trajectories, pack
from .em import ConvergenceMonitor, EMProblem, feature_scaling
from .features import FeatureSpec
from .online import OnlineFilter
from .params import StarParams
from .queries import NotFittedError
from .parallel import releases_threads
from .threads import blas_limited

__all__ = ['StarModel', 'NotFittedError', 'permute_phases']


def permute_phases(p: StarParams, perm) -> StarParams:
    """Parameters with phase ``perm[k]`` renamed to phase k (same model).

    Kept for existing callers; a fitted model is renumbered with
    :meth:`StarModel.permute_phases`, which keeps all its fitted attributes consistent."""
    return p.permuted(perm)


class StarModel:
    """Phase model of manipulation trajectories: STAR (state-dependent transitions), the
    ARHMM, or any registered transitions component.

    Parameters
    ----------
    n_phases : K.
    transitions : a registered transitions component: 'star' (per source phase a softmax of
        phi(s), the paper's model), 'arhmm' (a K x K matrix), 'recurrent' (destination-only
        softmax of phi(s)).
    dynamics : 'full' (learn [A B c]) or 'b_only' (A fixed: ``A``, default identity).
    A : the fixed A of 'b_only' ((n, n)).
    features : FeatureSpec of phi(s); default [s, 1] (the fitted spec is ``feature_spec_``).
    offset : learn the per-phase offset c_k (default None: True for 'full', False for
        'b_only'; the value used is ``offset_``).
    init : 'kmeans' (segment-and-regress, default) or 'random' (the paper's random B).
    init_params : StarParams to start EM from (overrides ``init``; use
        :meth:`arhmm_init_params` to give an ARHMM the same start as a STAR model).
    n_restarts : EM runs from different initializations; the best penalized objective wins.
    max_iter, tol : EM stops when the penalized objective gains < tol per transition.
    ridge : ridge of the dynamics regressions (pseudo-samples, scaled per regressor).
    cov_floor : covariance floor relative to the mean square of s' - A s per dimension.
    transition_l2 : L2 on the (standardized-feature) softmax weights.
    pseudocount : Dirichlet pseudo-count of the ARHMM transition matrix and initial vector.
    min_phase_weight : phases with fewer expected samples are re-seeded (reported in monitor_).
    random_state : seed / Generator.
    dynamics_groups : per group of state dimensions, ``{name, states: [NAME | index, ...],
        across_phases: switching | shared | observed, dynamics: full | b_only}``: which
        dimensions switch with the phase, which share one model across phases (e.g. the
        robot's tracking of its commands) and which are transition-only observations
        (e.g. a force sensor: in phi(s), not predicted); see
        ``components/dynamics_groups.py``.  Default None: every dimension switches.
    sticky : kappa >= 0, pseudo-transitions of staying per phase (a Dirichlet-style
        self-transition prior; 0: none).  STAR: kappa pseudo-observations of "stay" at the
        mean feature vector in each source phase's softmax regression; ARHMM: kappa added
        to each diagonal count.  Keeps EM from spending phases on brief controller quirks.
    state_names, action_names, phase_names : carried into model files (defaults filled in
        the fitted ``state_names_``, ``action_names_``, ``phase_names_``).

    n_threads : threads of the EM iterations (E-step and the M-step's sums over rows, see
        ``parallel.py``); None or 0: the cores available to the process (its CPU affinity,
        capped by OMP_NUM_THREADS / NUMBA_NUM_THREADS and an OpenMP threadpoolctl limit).
        The result does not depend on it: the rows are split into fixed blocks whose sums
        are added in a fixed order, so every thread count gives the same fit to the bit.
        The threads poll for ~1 ms before sleeping between the stages of an iteration
        (``threadteam.py``); ``OMP_WAIT_POLICY=passive`` makes them sleep at once.

    Constructor arguments are stored as given and never changed by :meth:`fit`
    (:meth:`get_params` / :meth:`set_params`, sklearn style); what fitting decides ends in
    ``_``.  For existing callers ``phase_names``/``state_names``/``action_names`` read the
    fitted names once the model is fitted (see the ``*_names`` properties).

    Building blocks shared with other fitting loops (``star_ros.training``, ``merge.py``):
    ``components()``, ``feature_spec_for(n)``, ``em_problem(batch)``, ``initialize(...)``,
    ``init_pieces(...)``, ``initialize_on(...)``, ``check_init_params(...)``,
    ``resolved_offset()`` (one-line calls of the owned :class:`ModelConfiguration`,
    ``configuration.py``, passing the fitted state names where they matter),
    ``check_fitted()`` (the parameters every query of ``queries.py`` takes),
    ``set_fitted(...)`` (the fitted attributes), ``set_fitted_names(n, m)``,
    ``time_order(batch, gamma)``.  The constructor arguments read as attributes
    (``model.n_phases``, ...) from the configuration; assigning one goes through
    :meth:`set_params`.
    """

    #: the initialization runs on a random subset of at most this many transitions
    #: (whole trajectories); EM then uses all data
    init_max_samples = 20000

    #: the initialization cuts trajectories longer than twice this into pieces of this many
    #: transitions: its segmentation loops over time steps, so one 20,000-step sequence would
    #: cost 100x a 200-step one where 100 pieces cost the same as 100 sequences (a cut only
    #: drops one sticky transition of the segmentation)
    init_piece_length = 200

    def __init__(self, n_phases: int = 3, transitions: str = 'star', dynamics: str = 'full',
                 A=None, features: Optional[FeatureSpec] = None, offset: Optional[bool] = None,
                 init: str = 'kmeans', init_params: Optional[StarParams] = None,
                 n_restarts: int = 1, max_iter: int = 200, tol: float = 1e-5,
                 ridge: float = 1e-3, cov_floor: float = 1e-4, transition_l2: float = 0.1,
                 pseudocount: float = 1e-2, min_phase_weight: float = 1.0,
                 random_state=None, state_names: Optional[Sequence[str]] = None,
                 action_names: Optional[Sequence[str]] = None,
                 phase_names: Optional[Sequence[str]] = None, phase_order: Optional[str] = 'time',
                 verbose: bool = False, n_threads: Optional[int] = None,
                 dynamics_groups: Optional[Sequence[dict]] = None, sticky: float = 0.0):
        self.metadata_: dict = {}
        self._config = ModelConfiguration(n_phases=n_phases, transitions=transitions, dynamics=dynamics, A=A,
                        features=features, offset=offset, init=init, init_params=init_params,
                        n_restarts=n_restarts, max_iter=max_iter, tol=tol, ridge=ridge,
                        cov_floor=cov_floor, transition_l2=transition_l2,
                        pseudocount=pseudocount, min_phase_weight=min_phase_weight,
                        random_state=random_state, state_names=state_names,
                        action_names=action_names, phase_names=phase_names,
                        phase_order=phase_order, verbose=verbose, n_threads=n_threads,
                        dynamics_groups=dynamics_groups, sticky=sticky)

    # ================================================================= fitting
    @releases_threads
    @blas_limited
    def fit(self, trajectories, callback: Optional[Callable[[int, float], Any]] = None,
            init_params: Optional[StarParams] = None) -> 'StarModel':
        """Fit by EM.  ``callback(iteration, log_likelihood)`` is called once per E-step.

        ``init_params`` (or the constructor's) starts the first restart from given parameters;
        ``initial_params_`` holds the start of the winning restart afterwards.
        """
        init_params = self.init_params if init_params is None else init_params
        t0 = time.perf_counter()
        trajs = as_trajectories(trajectories)
        n, m = trajs[0][0].shape[1], trajs[0][1].shape[1]
        batch = pack(trajs)
        prob = self.em_problem(batch)
        spec = self.feature_spec_for(n)
        rng = np.random.default_rng(self.random_state)
        mean, scale = feature_scaling(prob.phi_raw, prob.bias_mask)
        best = None
        restarts = []
        for r in range(max(1, self.n_restarts)):
            if init_params is not None and r == 0:
                p0 = self.check_init_params(init_params, n, m, spec)
            else:
                p0 = self.initialize(prob, trajs, rng, mean, scale)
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
            perm = self.time_order(batch, post.gamma)
            params = params.permuted(perm)
            mon.initial_params = mon.initial_params.permuted(perm)
            post = hmm.Posterior(post.gamma[:, perm], post.xi[:, perm][:, :, perm],
                                 post.log_likelihood, post.alpha[:, perm])
        self.initial_params_ = mon.initial_params
        occ = post.gamma.sum(0)
        return self.set_fitted(params, mon, spec, n, m, {
            'n_trajectories': len(trajs), 'n_transitions': int(batch.n_samples),
            'log_likelihood': float(mon.history[-1]), 'objective': float(mon.objective_history[-1]),
            'n_iter': int(mon.n_iter), 'converged': bool(mon.converged),
            'restart_objectives': [float(x) for x in restarts],
            'phase_occupancy': (occ / occ.sum()).tolist(), 'reseeded': list(mon.reseeded),
            'init': 'init_params' if init_params is not None else self.init,
            'fit_seconds': time.perf_counter() - t0,
        })

    def set_fitted(self, params: StarParams, monitor: ConvergenceMonitor, features: FeatureSpec,
                   n_state: int, n_action: int, training_summary: dict) -> 'StarModel':
        """Set the fitted attributes (``params_``, ``monitor_``, ``feature_spec_``, the feature
        scaling, the sizes, ``offset_``, the fitted names, ``training_summary_``): the one
        place every fit (``fit``, ``star_ros.training``, ``merge_phases``, ``from_params``)
        sets them.  Returns self."""
        self.params_ = params
        self.monitor_ = monitor
        self.feature_spec_ = features
        self.feature_scaling_ = (params.feature_mean.copy(), params.feature_scale.copy())
        self.n_state_, self.n_action_, self.n_features_ = n_state, n_action, features.dim
        self.offset_ = self.resolved_offset()
        self.set_fitted_names(n_state, n_action)
        self.training_summary_ = training_summary
        return self

    @staticmethod
    def time_order(batch, gamma) -> np.ndarray:
        """Phases sorted by their mean relative time t / T within the trajectories."""
        t = batch.time_index().astype(float)
        T = batch.lengths[batch.order][batch.rank_index()].astype(float)
        u = (t + 0.5) / T
        occ = gamma.sum(0)
        mean_u = (gamma * u[:, None]).sum(0) / np.maximum(occ, 1e-300)
        return np.argsort(mean_u, kind='stable')

    def set_fitted_names(self, n: int, m: int) -> None:
        """Fitted names: the given ones, else the feature spec's / defaults."""
        given = self._config.get_params()
        fs = getattr(self, 'feature_spec_', None)
        self.state_names_ = (list(given['state_names'])
                             if given['state_names'] and len(given['state_names']) == n
                             else list(fs.state_names) if fs is not None and fs.n_state == n
                             else [f's{i}' for i in range(n)])
        self.action_names_ = (list(given['action_names'])
                              if given['action_names'] and len(given['action_names']) == m
                              else [f'a{i}' for i in range(m)])
        self.phase_names_ = (list(given['phase_names'])
                             if given['phase_names'] and len(given['phase_names']) == self.n_phases
                             else [f'phase{k}' for k in range(self.n_phases)])

    def permute_phases(self, order, phase_names: Optional[Sequence[str]] = None) -> 'StarModel':
        """Renumber the phases in place: new phase k is old phase ``order[k]``.

        Everything fitted follows: ``params_``, ``initial_params_``, the training summary's
        ``phase_occupancy`` and the phase names (unless new ``phase_names`` are given, e.g.
        label names after aligning the phases to labels).  Returns self.
        """
        p = self.check_fitted()
        order = np.asarray(order)
        self.params_ = p.permuted(order)
        init = getattr(self, 'initial_params_', None)
        if init is not None:
            self.initial_params_ = init.permuted(order)
        occ = (getattr(self, 'training_summary_', None) or {}).get('phase_occupancy')
        if occ is not None:
            self.training_summary_['phase_occupancy'] = [occ[int(k)] for k in order]
        names = self.phase_names_
        self.phase_names_ = (checked_names(phase_names, self.n_phases, 'phase_names')
                             if phase_names is not None else [names[int(k)] for k in order])
        return self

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
                                               names if names and len(names) == params.n_state
                                               else None, ops=params.feature_ops)
        if not (np.array_equal(features.matrix, params.feature_matrix)
                and np.array_equal(features.offset, params.feature_offset)
                and (features.ops is None) == (params.feature_ops is None)
                and (features.ops is None or np.array_equal(features.ops, params.feature_ops))):
            raise ValueError('features do not match params.feature_matrix/feature_offset/'
                             'feature_ops')
        A = kwargs.pop('A', None)
        if dynamics == 'b_only' and A is None and not kwargs.get('dynamics_groups'):
            A = params.A[0]
            if not np.allclose(params.A, A):
                raise ValueError("b_only needs one A shared by all phases")
        offset = kwargs.pop('offset', None)
        if offset is None:
            offset = bool(np.any(params.c != 0)) or dynamics == 'full'
        model = cls(n_phases=params.n_phases, transitions=transitions, dynamics=dynamics, A=A,
                    features=features, offset=offset, **kwargs)
        return model.set_fitted(params, ConvergenceMonitor(model.tol, model.max_iter), features,
                                params.n_state, params.n_action, {})

    # ================================================================= configuration
    # (constructor arguments and what they build: ``configuration.py``)
    def get_params(self) -> dict:
        """Constructor arguments as given (sklearn style)."""
        return self._config.get_params()

    def set_params(self, **params) -> 'StarModel':
        """Set constructor arguments (validated); the fitted attributes are left alone."""
        self._config.set_params(**params)
        return self

    # the names read the fitted names once fitted (existing callers read model.phase_names)
    def _names(self, key):
        fitted = self.__dict__.get(key + '_')
        return list(fitted) if fitted is not None else getattr(self._config, key)

    state_names = property(lambda self: self._names('state_names'),
                           lambda self, v: self.set_params(state_names=v))
    action_names = property(lambda self: self._names('action_names'),
                            lambda self, v: self.set_params(action_names=v))
    phase_names = property(lambda self: self._names('phase_names'),
                           lambda self, v: self._set_phase_names(v))

    def _set_phase_names(self, names):
        self.set_params(phase_names=names)
        if names is not None and 'phase_names_' in self.__dict__:
            self.__dict__['phase_names_'] = checked_names(names, self.n_phases, 'phase_names')

    def resolved_offset(self) -> bool:
        return self._config.resolved_offset()

    def dynamics_groups_for(self, n: Optional[int] = None):
        return self._config.dynamics_groups_for(n, self.__dict__.get('state_names_'))

    def components(self, n: Optional[int] = None):
        return self._config.components(n, self.__dict__.get('state_names_'))

    def feature_spec_for(self, n: int) -> FeatureSpec:
        return self._config.feature_spec_for(n)

    def em_problem(self, batch) -> EMProblem:
        return self._config.em_problem(batch, self.__dict__.get('state_names_'))

    def check_init_params(self, p: StarParams, n: int, m: int, spec: FeatureSpec) -> StarParams:
        return self._config.check_init_params(p, n, m, spec)

    def init_pieces(self, lengths, rng) -> Optional[list]:
        return self._config.init_pieces(lengths, rng, self.init_max_samples,
                                        self.init_piece_length)

    def initialize(self, prob: EMProblem, trajs, rng, mean, scale) -> StarParams:
        return self._config.initialize(prob, trajs, rng, mean, scale, self.init_max_samples,
                                       self.init_piece_length, self.__dict__.get('state_names_'))

    def initialize_on(self, sub: EMProblem, rng, mean, scale) -> StarParams:
        return self._config.initialize_on(sub, rng, mean, scale)

    @blas_limited
    def initial_parameters(self, trajectories, random_state=None) -> StarParams:
        """The parameters EM would start from (``init``), without running EM."""
        trajs = as_trajectories(trajectories)
        prob = self.em_problem(pack(trajs))
        rng = np.random.default_rng(self.random_state if random_state is None else random_state)
        mean, scale = feature_scaling(prob.phi_raw, prob.bias_mask)
        return self.initialize(prob, trajs, rng, mean, scale)

    def arhmm_init_params(self, star_params: StarParams, trajectories) -> StarParams:
        """ARHMM start equivalent to ``star_params``: same dynamics, data-averaged transitions."""
        batch = pack(as_trajectories(trajectories))
        return star_params.arhmm_from_batch(batch)

    # ================================================================= queries
    # (inference with the fitted parameters: the functions of ``queries.py``)
    def check_fitted(self) -> StarParams:
        """The fitted parameters ``params_`` (NotFittedError without them)."""
        p = getattr(self, 'params_', None)
        if p is None:
            raise NotFittedError('this StarModel is not fitted; call fit() or from_params()')
        return p

    def log_likelihoods(self, trajectories) -> np.ndarray:
        """(S,) log p(s_1..s_T | s_0, a) per trajectory, input order."""
        return queries.log_likelihoods(self.check_fitted(), trajectories)

    def score(self, trajectories) -> float:
        """Total log-likelihood of the trajectories (sum over trajectories)."""
        return float(self.log_likelihoods(trajectories).sum())

    def filter(self, trajectory):
        """(T, K) filtered p(rho_t | s_0..s_{t+1}, a_0..a_t) (a list in, a list out)."""
        return queries.filter(self.check_fitted(), trajectory)

    def predict_proba(self, trajectory):
        """(T, K) smoothed p(rho_t | s_0..s_T, a) (a list in, a list out)."""
        return queries.predict_proba(self.check_fitted(), trajectory)

    def posterior(self, trajectories):
        """Full forward-backward result on the packed batch: (batch, Posterior)."""
        return queries.posterior(self.check_fitted(), trajectories)

    def predict(self, trajectory):
        """(T,) Viterbi phase path (a list in, a list out)."""
        return queries.predict(self.check_fitted(), trajectory)

    def sample(self, s0, actions, n_samples: int = 1, rng=None):
        """Sample ``n_samples`` trajectories forward from ``s0`` under ``actions`` (T, m).

        Returns (states (n_samples, T+1, n), phases (n_samples, T)).
        """
        return queries.sample(self.check_fitted(), s0, actions, n_samples, rng)

    def forecast(self, states, actions, future_actions, n_samples: int = 0, rng=None):
        """Predict ahead from the middle of an episode: filter the prefix ``states``
        s_0..s_t (t+1, n) / ``actions`` a_0..a_{t-1} (t, m), then roll the phase mixture (and
        ``n_samples`` sampled futures) over ``future_actions`` a_t..a_{t+H-1} (H, m).

        Returns a :class:`~star_ros.model.forecast.Forecast`: ``mean`` (H, n) of
        s_{t+1}..s_{t+H}, ``phase_probs`` (H, K), ``samples`` (S, H, n) or None.
        """
        from .forecast import forecast
        return forecast(self, states, actions, future_actions, n_samples, rng)

    def online_filter(self) -> OnlineFilter:
        """An :class:`OnlineFilter` of the fitted parameters (for live use)."""
        return queries.online_filter(self.check_fitted())

    def filter_init(self) -> inf.FilterState:
        return queries.filter_init(self.check_fitted())

    def filter_step(self, fs: inf.FilterState, s_k, a_k) -> inf.FilterResult:
        return queries.filter_step(fs, s_k, a_k)

    # ================================================================= model size
    def n_free_parameters(self) -> int:
        """Free parameters (for BIC): dynamics coefficients, covariances, transitions."""
        p = self.check_fitted()
        K, n, m, d = p.n_phases, p.n_state, p.n_action, p.n_features
        dyn, init, trans = self.components(n)
        return dyn.n_free(K, n, m) + trans.n_free(K, d) + init.n_free(K, d)

    # ================================================================= merging
    @blas_limited
    def merge_phases(self, i: int, j: int, trajectories, max_iter: Optional[int] = None) -> 'StarModel':
        """Merge phases i and j into one (index min(i, j)); returns a new fitted model
        (see :func:`star_ros.model.merge.merge_phases`)."""
        from .merge import merge_phases
        return merge_phases(self, i, j, trajectories, max_iter)



def _argument(name: str) -> property:
    """A constructor argument read from the model's configuration (set via set_params)."""
    return property(lambda self: getattr(self._config, name),
                    lambda self, v: self.set_params(**{name: v}),
                    doc=f'Constructor argument ``{name}`` (see :class:`StarModel`).')


for _name in PARAM_NAMES:
    if _name not in ('state_names', 'action_names', 'phase_names'):
        setattr(StarModel, _name, _argument(_name))
del _name
