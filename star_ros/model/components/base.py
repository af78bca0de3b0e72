"""The component interface and the registry of phase-model components.

A phase model is three components: the initial-phase model p(rho_0 | s_0), the transitions
p(rho_t | rho_{t-1}, s_t) and the dynamics p(s_{t+1} | s_t, a_t, rho_t).  The initial and
transition components below act on the standardized transition features phi~(s) (N, d) and
own named arrays (a dict); each provides

=====================  ==========================================================================
``shapes(K, d)``       array name -> shape (the names are unique across all components)
``default_arrays``     the neutral (sticky) start
``validate(arrays)``   ValueError on invalid probabilities
``log_probs`` /        (S, K) for the initial model; (N, K, K), or (K, K) when
``probs``              ``state_dependent`` is False, for transitions
``m_step``             the exact (or never worse) maximizer of the expected complete-data
                       log-likelihood plus ``log_prior``: EM is monotone by construction
``log_prior(arrays)``  the penalty its M-step maximizes with the data term
``sticky_log_prior``   the self-transition prior (``sticky`` pseudo-stays per phase; 0 if off)
``permute``            arrays with phase ``perm[k]`` renamed k
``n_free(K, d)``       free parameters (for BIC)
=====================  ==========================================================================

Transitions also give ``logit_weights(arrays)`` ((K, K, d) logits W[i, j] . phi~, or None for a
state-independent matrix) -- all the online filter needs -- and the name of the initial
model they pair with.  Register a new one with :func:`register_transitions` (see the
``recurrent`` transitions in ``transitions.py``: one class, one file).
"""
from __future__ import annotations

from typing import Dict, Type

__all__ = ['sticky_point', 'InitialModel', 'Transitions', 'INITIAL_MODELS', 'TRANSITIONS',
           'register_initial', 'register_transitions', 'transitions_class', 'initial_class']


def sticky_point(phi):
    """(d,) where the sticky prior's pseudo-stays sit: the standardized feature vector of the
    mean state -- 0 on the standardized features (their mean over the data), the constant on
    the constant (bias) columns of ``phi`` (N, d)."""
    import numpy as np
    phi = np.asarray(phi)
    if phi.shape[0] == 0:
        return np.zeros(phi.shape[1])
    const = np.all(phi == phi[0], axis=0)
    return np.where(const, phi[0], 0.0)


class InitialModel:
    """Base of the initial-phase models (see the module docstring for the interface)."""
    name = ''

    def __init__(self, l2: float = 0.1, pseudocount: float = 1e-2):
        self.l2 = float(l2)
        self.pseudocount = float(pseudocount)


class Transitions:
    """Base of the transition models (see the module docstring for the interface)."""
    name = ''
    initial = ''                 # name of the InitialModel this transition model pairs with
    state_dependent = True

    def sticky_log_prior(self, arrays, point) -> float:
        """``sticky`` times the sum over phases i of log p(stay in i | features ``point``)."""
        if self.sticky == 0:
            return 0.0
        import numpy as np
        lp = self.log_probs(arrays, np.asarray(point)[None])
        lp = lp[0] if lp.ndim == 3 else lp
        return self.sticky * float(np.trace(lp))

    #: Newton steps of a softmax M-step per EM iteration.  One guarded step (never worse,
    #: see softmax_regression.newton_minimize) is a generalized EM step: EM stays monotone
    #: and reaches the same fixed point.  On bench_model.py's data it needs 13 EM iterations
    #: instead of 10 with the regressions solved to convergence (up to 50 steps), each ~40 %
    #: cheaper: whole fits take the same time, and in a sharded fit the K = 3 regressions
    #: make 9 round trips to the shards per M-step instead of 10-30.
    NEWTON_STEPS = 1

    def __init__(self, l2: float = 0.1, pseudocount: float = 1e-2,
                 maxiter: int = NEWTON_STEPS, sticky: float = 0.0):
        self.l2 = float(l2)
        self.pseudocount = float(pseudocount)
        self.sticky = float(sticky)
        if self.sticky < 0:
            raise ValueError(f'sticky must be >= 0, not {sticky!r}')
        self.maxiter = int(maxiter)

    def logit_weights(self, arrays):
        return None


INITIAL_MODELS: Dict[str, Type[InitialModel]] = {}
TRANSITIONS: Dict[str, Type[Transitions]] = {}


def _check_names(cls, K=3, d=2):
    taken = set()
    for other in list(INITIAL_MODELS.values()) + list(TRANSITIONS.values()):
        if other is not cls:
            taken |= set(other.shapes(K, d))
    clash = taken & set(cls.shapes(K, d))
    if clash:
        raise ValueError(f'{cls.__name__}: array names {sorted(clash)} are taken')


def register_initial(cls):
    _check_names(cls)
    INITIAL_MODELS[cls.name] = cls
    return cls


def register_transitions(cls):
    _check_names(cls)
    TRANSITIONS[cls.name] = cls
    return cls


def transitions_class(name: str) -> Type[Transitions]:
    try:
        return TRANSITIONS[name]
    except KeyError:
        raise ValueError(f'transitions must be one of {sorted(TRANSITIONS)}, not {name!r}') from None


def initial_class(name: str) -> Type[InitialModel]:
    try:
        return INITIAL_MODELS[name]
    except KeyError:
        raise ValueError(f'initial model must be one of {sorted(INITIAL_MODELS)}, '
                         f'not {name!r}') from None
