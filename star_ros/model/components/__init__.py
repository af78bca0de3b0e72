"""Components of the phase model: initial-phase models, transitions, dynamics (see base)."""
from .base import (INITIAL_MODELS, TRANSITIONS, InitialModel, Transitions, initial_class,
                   register_initial, register_transitions, transitions_class)
from .dynamics import (DYNAMICS_ARRAYS, DynamicsData, GaussianDynamics, dynamics_matrix,
                       emission_log_likelihoods, emission_regressors, whitening)
from .initial import SoftmaxInitial, VectorInitial
from .softmax_regression import (SoftmaxRegressionTerms, fit_softmax_regression,
                                 newton_minimize, softmax_regression_hessian,
                                 softmax_regression_objective)
from .transitions import RecurrentTransitions, StarTransitions, StationaryTransitions

__all__ = ['INITIAL_MODELS', 'TRANSITIONS', 'InitialModel', 'Transitions', 'initial_class',
           'register_initial', 'register_transitions', 'transitions_class', 'DYNAMICS_ARRAYS',
           'DynamicsData', 'GaussianDynamics', 'dynamics_matrix', 'emission_log_likelihoods',
           'emission_regressors', 'whitening', 'SoftmaxInitial', 'VectorInitial',
           'fit_softmax_regression', 'newton_minimize', 'SoftmaxRegressionTerms',
           'softmax_regression_hessian', 'softmax_regression_objective',
           'RecurrentTransitions', 'StarTransitions', 'StationaryTransitions']
