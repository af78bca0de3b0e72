"""What a StarModel's constructor arguments build before EM runs: validation of the
arguments (sklearn-style ``get_params``/``set_params``), the components, the feature spec,
the EM problem and the parameters EM starts from.

:class:`ModelConfiguration` is an object :class:`star_ros.model.model.StarModel` owns
(``model._config``, built from the constructor arguments): it holds the arguments as given
and knows nothing fitted.  Where a fitted model's state matters it is passed in explicitly
(``state_names``: the fitted state names, which name the states of ``dynamics_groups``;
``max_samples``/``piece_length``: the initialization's subset, StarModel's class attributes).
Its methods are the building blocks other fitting loops share (``star_ros.training``,
``merge.py``), reached through StarModel's one-line methods of the same names.
"""
from __future__ import annotations

import numpy as np

from .components import GaussianDynamics, initial_class, transitions_class
from .components.dynamics_groups import resolve_groups
from .data import pack
from .em import EMProblem
from .features import FeatureSpec
from .params import StarParams
from .parallel import resolve_threads

__all__ = ['ModelConfiguration', 'PARAM_NAMES', 'checked_names']

#: StarModel's constructor arguments, in order
PARAM_NAMES = ('n_phases', 'transitions', 'dynamics', 'A', 'features', 'offset', 'init',
               'init_params', 'n_restarts', 'max_iter', 'tol', 'ridge', 'cov_floor',
               'transition_l2', 'pseudocount', 'min_phase_weight', 'random_state',
               'state_names', 'action_names', 'phase_names', 'phase_order', 'verbose',
               'n_threads', 'dynamics_groups', 'sticky')


def checked_names(names, size, what):
    """``names`` as a list of str of length ``size`` (ValueError naming ``what`` else)."""
    names = [str(x) for x in names]
    if len(names) != size:
        raise ValueError(f'{what} has {len(names)} entries, expected {size}')
    return names


class ModelConfiguration:
    """Constructor arguments of a StarModel (validated, attributes of the same names) and what
    they build (see :class:`star_ros.model.model.StarModel` for the arguments)."""

    def __init__(self, **params):
        missing = set(PARAM_NAMES) - set(params)
        if missing:
            raise TypeError(f'ModelConfiguration: missing argument(s) {sorted(missing)}')
        self.set_params(**params)

    def get_params(self) -> dict:
        """Constructor arguments as given (sklearn style)."""
        return {k: self.__dict__[k] for k in PARAM_NAMES}

    def set_params(self, **params) -> 'ModelConfiguration':
        """Set constructor arguments (validated and cast, as StarModel.set_params)."""
        unknown = set(params) - set(PARAM_NAMES)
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

    def resolved_offset(self) -> bool:
        """Whether c_k is learned: ``offset``, default True for 'full' dynamics."""
        return (self.dynamics == 'full') if self.offset is None else bool(self.offset)

    def dynamics_groups_for(self, n: int | None = None, state_names=None):
        """The resolved :class:`DynamicsGroup` tuple (None without groups); ``state_names``:
        the fitted state names (they win over the given ones)."""
        if not self.dynamics_groups:
            return None
        names = state_names or self.state_names
        if n is None:
            if names is None:
                raise ValueError('dynamics_groups need state_names or the data to resolve')
            n = len(names)
        return resolve_groups(self.dynamics_groups, n, names if names and len(names) == n else None,
                              self.dynamics)

    def components(self, n: int | None = None, state_names=None):
        """(dynamics, initial model, transitions) components of the arguments."""
        dyn = GaussianDynamics(self.dynamics, self.A, self.resolved_offset(), self.ridge,
                               self.cov_floor, groups=self.dynamics_groups_for(n, state_names))
        trans = transitions_class(self.transitions)(l2=self.transition_l2,
                                                    pseudocount=self.pseudocount,
                                                    sticky=self.sticky)
        init = initial_class(trans.initial)(l2=self.transition_l2, pseudocount=self.pseudocount)
        return dyn, init, trans

    def feature_spec_for(self, n: int) -> FeatureSpec:
        """The feature spec of n-dimensional states: ``features``, else [s, 1]."""
        if self.features is not None:
            if self.features.n_state != n:
                raise ValueError(f'features are declared over {self.features.n_state} state dims, '
                                 f'data has {n}')
            return self.features
        names = self.state_names
        return FeatureSpec.all_states(names if names and len(names) == n else n)

    def em_problem(self, batch, state_names=None) -> EMProblem:
        """The EM problem of a packed batch (``state_names``: as :meth:`components`)."""
        spec = self.feature_spec_for(batch.states.shape[1])
        dyn, ini, tr = self.components(batch.states.shape[1], state_names)
        return EMProblem(batch, self.n_phases, dyn, ini, tr, spec.matrix, spec.offset,
                         spec.bias_mask, self.min_phase_weight, n_threads=self.n_threads,
                         feature_ops=spec.ops)

    def check_init_params(self, p: StarParams, n: int, m: int, spec: FeatureSpec) -> StarParams:
        """``p`` if it can start EM of these arguments on (n, m)-dimensional data."""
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
    @staticmethod
    def init_pieces(lengths, rng, max_samples: int,
                    piece_length: int) -> list[tuple[int, int, int]] | None:
        """The pieces of data the initialization runs on: ``(trajectory, first, end)``
        transition ranges in the order they are packed, or None for all trajectories as they
        are: pieces of ``piece_length`` transitions of trajectories longer than twice that,
        a random subset of at most about ``max_samples`` transitions.  Needs only the
        trajectories' lengths (T each, in their order), so a sharded fit chooses the same
        pieces from the same ``rng`` without gathering the data."""
        L = piece_length
        lengths = [int(T) for T in lengths]
        pieces = [(i, 0, T) for i, T in enumerate(lengths)]
        if any(T > 2 * L for T in lengths):
            pieces = []
            for i, T in enumerate(lengths):
                for c in (range(0, T, L) if T > 2 * L else [0]):
                    end = T if (T <= 2 * L or c + L >= T) else c + L
                    if end - c >= 1:
                        pieces.append((i, c, end))
        if sum(e - c for _, c, e in pieces) > max_samples:
            order = rng.permutation(len(pieces))
            lens = np.array([pieces[i][2] - pieces[i][1] for i in order])
            k = int(np.searchsorted(np.cumsum(lens), max_samples)) + 1
            return [pieces[i] for i in order[:k]]
        return None if len(pieces) == len(lengths) else pieces

    def initialize(self, prob: EMProblem, trajs, rng, mean, scale, max_samples: int,
                   piece_length: int, state_names=None) -> StarParams:
        """The parameters EM starts from, fitted on the pieces :meth:`init_pieces` chooses
        (``prob`` itself when that is all the data)."""
        pieces = self.init_pieces([a.shape[0] for _, a in trajs], rng, max_samples, piece_length)
        if pieces is None:
            sub = prob
        else:
            sub = self.em_problem(pack([(trajs[i][0][c:e + 1], trajs[i][1][c:e])
                                        for i, c, e in pieces]), state_names)
        return self.initialize_on(sub, rng, mean, scale)

    def initialize_on(self, sub: EMProblem, rng, mean, scale) -> StarParams:
        """The starting parameters (``init``) fitted on the problem of the chosen pieces."""
        if self.init == 'random':
            return sub.init_random(rng, mean, scale)
        return sub.init_kmeans(rng, mean, scale)
