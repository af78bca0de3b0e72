"""What a StarModel's constructor arguments build before EM runs: validation of the
arguments (sklearn-style ``get_params``/``set_params``), the names, the components, the
feature spec, the EM problem and the parameters EM starts from.

:class:`ModelConfiguration` is a base class of :class:`star_ros.model.model.StarModel`; its
methods are the building blocks other fitting loops share (``star_ros.training``,
``merge.py``).
"""
from __future__ import annotations

import numpy as np

from .components import GaussianDynamics, initial_class, transitions_class
from .components.dynamics_groups import resolve_groups
from .data import as_trajectories, pack
from .em import EMProblem, feature_scaling
from .features import FeatureSpec
from .params import StarParams
from .parallel import resolve_threads
from .threads import blas_limited

__all__ = ['ModelConfiguration']


class ModelConfiguration:
    """Constructor arguments of a StarModel and what they build (see
    :class:`star_ros.model.model.StarModel` for the arguments)."""

    _PARAM_NAMES = ('n_phases', 'transitions', 'dynamics', 'A', 'features', 'offset', 'init',
                    'init_params', 'n_restarts', 'max_iter', 'tol', 'ridge', 'cov_floor',
                    'transition_l2', 'pseudocount', 'min_phase_weight', 'random_state',
                    'state_names', 'action_names', 'phase_names', 'phase_order', 'verbose',
                    'n_threads', 'dynamics_groups', 'sticky')

    def get_params(self) -> dict:
        """Constructor arguments as given (sklearn style)."""
        return {k: self.__dict__[k] for k in self._PARAM_NAMES}

    def set_params(self, **params) -> 'StarModel':
        """Set constructor arguments (validated); the fitted attributes are left alone."""
        unknown = set(params) - set(self._PARAM_NAMES)
        if unknown:
            raise ValueError(f'set_params: unknown parameter(s) {sorted(unknown)}')
        if 'transitions' in params:
            transitions_class(params['transitions'])          # ValueError naming the choices
        if params.get('dynamics', 'full') not in ('full', 'b_only'):
            raise ValueError(f"dynamics must be 'full' or 'b_only', not {params['dynamics']!r}")
        if params.get('init', 'kmeans') not in ('kmeans', 'random'):
            raise ValueError(f"init must be 'kmeans' or 'random', not {params['init']!r}")
        if 'n_phases' in params and int(params['n_phases']) < 1:
            raise ValueError('n_phases must be >= 1')
        if params.get('n_threads') is not None:
            params['n_threads'] = int(params['n_threads'])
            resolve_threads(params['n_threads'])                # ValueError if negative
        if float(params.get('sticky', 0.0) or 0.0) < 0:
            raise ValueError(f"sticky must be >= 0, not {params['sticky']!r}")
        if params.get('dynamics_groups'):
            groups = params['dynamics_groups']
            names = params.get('state_names', self.__dict__.get('state_names'))
            if names is not None:       # names known: check now (else at fit time)
                resolve_groups(groups, len(names), names,
                               params.get('dynamics', self.__dict__.get('dynamics', 'full')))
        if params.get('phase_order', 'time') not in ('time', None):
            raise ValueError(f"phase_order must be 'time' or None, not {params['phase_order']!r}")
        casts = {'n_phases': int, 'n_restarts': int, 'max_iter': int, 'tol': float,
                 'ridge': float, 'cov_floor': float, 'transition_l2': float,
                 'pseudocount': float, 'min_phase_weight': float, 'sticky': float}
        for k, v in params.items():
            if k in casts:
                v = casts[k](v)
            elif k == 'A' and v is not None:
                v = np.array(v, dtype=float)
            elif k in ('state_names', 'action_names', 'phase_names') and v is not None:
                v = list(v)
            elif k == 'offset' and v is not None:
                v = bool(v)
            elif k == 'dynamics_groups':
                v = [dict(g) if not hasattr(g, 'to_dict') else g.to_dict() for g in v] if v else None
            self.__dict__[k] = v
        return self

    # the names read the fitted names once fitted (existing callers read model.phase_names)
    def _names(self, key):
        fitted = self.__dict__.get(key + '_')
        return list(fitted) if fitted is not None else self.__dict__.get(key)

    state_names = property(lambda self: self._names('state_names'),
                           lambda self, v: self.set_params(state_names=v))
    action_names = property(lambda self: self._names('action_names'),
                            lambda self, v: self.set_params(action_names=v))
    phase_names = property(lambda self: self._names('phase_names'),
                           lambda self, v: self._set_phase_names(v))

    def _set_phase_names(self, names):
        self.set_params(phase_names=names)
        if names is not None and 'phase_names_' in self.__dict__:
            self.__dict__['phase_names_'] = self._checked_names(names, self.n_phases, 'phase_names')

    @staticmethod
    def _checked_names(names, size, what):
        names = [str(x) for x in names]
        if len(names) != size:
            raise ValueError(f'{what} has {len(names)} entries, expected {size}')
        return names

    def resolved_offset(self) -> bool:
        return (self.dynamics == 'full') if self.offset is None else bool(self.offset)

    def dynamics_groups_for(self, n: int | None = None):
        """The resolved :class:`DynamicsGroup` tuple (None without groups)."""
        if not self.dynamics_groups:
            return None
        names = self.__dict__.get('state_names_') or self.__dict__.get('state_names')
        if n is None:
            if names is None:
                raise ValueError('dynamics_groups need state_names or the data to resolve')
            n = len(names)
        return resolve_groups(self.dynamics_groups, n, names if names and len(names) == n else None,
                              self.dynamics)

    def components(self, n: int | None = None):
        dyn = GaussianDynamics(self.dynamics, self.A, self.resolved_offset(), self.ridge,
                               self.cov_floor, groups=self.dynamics_groups_for(n))
        trans = transitions_class(self.transitions)(l2=self.transition_l2,
                                                    pseudocount=self.pseudocount,
                                                    sticky=self.sticky)
        init = initial_class(trans.initial)(l2=self.transition_l2, pseudocount=self.pseudocount)
        return dyn, init, trans

    def feature_spec_for(self, n: int) -> FeatureSpec:
        if self.features is not None:
            if self.features.n_state != n:
                raise ValueError(f'features are declared over {self.features.n_state} state dims, '
                                 f'data has {n}')
            return self.features
        names = self.__dict__['state_names']
        return FeatureSpec.all_states(names if names and len(names) == n else n)

    def em_problem(self, batch) -> EMProblem:
        spec = self.feature_spec_for(batch.states.shape[1])
        dyn, ini, tr = self.components(batch.states.shape[1])
        return EMProblem(batch, self.n_phases, dyn, ini, tr, spec.matrix, spec.offset,
                         spec.bias_mask, self.min_phase_weight,
                         n_threads=self.__dict__.get('n_threads'))

    def check_init_params(self, p: StarParams, n: int, m: int, spec: FeatureSpec) -> StarParams:
        if not isinstance(p, StarParams):
            raise TypeError('init_params must be a StarParams')
        if p.kind != self.transitions:
            raise ValueError(f'init_params are {p.kind} parameters but transitions={self.transitions!r}'
                             ' (use arhmm_init_params to convert STAR parameters)')
        if (p.n_phases, p.n_state, p.n_action, p.n_features) != (self.n_phases, n, m, spec.dim):
            raise ValueError(f'init_params have K={p.n_phases}, n={p.n_state}, m={p.n_action}, '
                             f'd={p.n_features}; expected K={self.n_phases}, n={n}, m={m}, d={spec.dim}')
        return p

    # ================================================================= initialization
    @blas_limited
    def initial_parameters(self, trajectories, random_state=None) -> StarParams:
        """The parameters EM would start from (``init``), without running EM."""
        trajs = as_trajectories(trajectories)
        batch = pack(trajs)
        prob = self.em_problem(batch)
        rng = np.random.default_rng(self.random_state if random_state is None else random_state)
        mean, scale = feature_scaling(prob.phi_raw, prob.bias_mask)
        return self.initialize(prob, trajs, rng, mean, scale)

    def arhmm_init_params(self, star_params: StarParams, trajectories) -> StarParams:
        """ARHMM start equivalent to ``star_params``: same dynamics, data-averaged transitions."""
        batch = pack(as_trajectories(trajectories))
        return star_params.arhmm_from_batch(batch)

    #: the initialization runs on a random subset of at most this many transitions
    #: (whole trajectories); EM then uses all data
    init_max_samples = 20000

    #: the initialization cuts trajectories longer than twice this into pieces of this many
    #: transitions: its segmentation loops over time steps, so one 20,000-step sequence would
    #: cost 100x a 200-step one where 100 pieces cost the same as 100 sequences (a cut only
    #: drops one sticky transition of the segmentation)
    init_piece_length = 200

    def init_pieces(self, lengths, rng) -> list[tuple[int, int, int]] | None:
        """The pieces of data the initialization runs on: ``(trajectory, first, end)``
        transition ranges in the order they are packed, or None for all trajectories as they
        are.  Needs only the trajectories' lengths (T each, in their order), so a sharded
        fit chooses the same pieces from the same ``rng`` without gathering the data."""
        L = self.init_piece_length
        lengths = [int(T) for T in lengths]
        pieces = [(i, 0, T) for i, T in enumerate(lengths)]
        if any(T > 2 * L for T in lengths):
            pieces = []
            for i, T in enumerate(lengths):
                for c in (range(0, T, L) if T > 2 * L else [0]):
                    end = T if (T <= 2 * L or c + L >= T) else c + L
                    if end - c >= 1:
                        pieces.append((i, c, end))
        if sum(e - c for _, c, e in pieces) > self.init_max_samples:
            order = rng.permutation(len(pieces))
            lens = np.array([pieces[i][2] - pieces[i][1] for i in order])
            k = int(np.searchsorted(np.cumsum(lens), self.init_max_samples)) + 1
            return [pieces[i] for i in order[:k]]
        return None if len(pieces) == len(lengths) else pieces

    def initialize(self, prob: EMProblem, trajs, rng, mean, scale) -> StarParams:
        pieces = self.init_pieces([a.shape[0] for _, a in trajs], rng)
        if pieces is None:
            sub = prob
        else:
            sub = self.em_problem(pack([(trajs[i][0][c:e + 1], trajs[i][1][c:e])
                                        for i, c, e in pieces]))
        return self.initialize_on(sub, rng, mean, scale)

    def initialize_on(self, sub: EMProblem, rng, mean, scale) -> StarParams:
        """The starting parameters (``init``) fitted on the problem of the chosen pieces."""
        if self.init == 'random':
            return sub.init_random(rng, mean, scale)
        return sub.init_kmeans(rng, mean, scale)
