"""Phase model core: phase-switching affine Gaussian dynamics with state-dependent (STAR),
stationary (ARHMM) or destination-only ('recurrent') phase transitions, EM learning and an
online filter.

Pure numpy/scipy; never imports rclpy.  See ``docs/architecture.md``::

    from star_ros.model import (FeatureSpec, StarModel, StarParams, OnlineFilter, FilterResult,
                                save_model, load_model, ModelFileError)

Layers (each imports only the ones above it): ``numerics``, ``data``, ``features`` ->
``components`` (initial models, transitions, dynamics; a registry) -> ``params`` -> ``hmm``
(inference on arrays), ``online`` (OnlineFilter) -> ``inference`` (model terms, sampling),
``em`` -> ``configuration`` (constructor arguments, EM set-up), ``queries`` (inference
functions of fitted parameters), ``criteria`` (BIC) -> ``merge`` -> ``model`` (StarModel) -> ``selection``, ``io``,
``describe``.
"""
from .features import FeatureSpec, FeatureSpecError
from .params import RawTransitionWeights, StarParams
from .data import TrajectoryError
from .components import INITIAL_MODELS, TRANSITIONS, register_transitions
from .online import FilterResult, FilterState, OnlineFilter
from .inference import filter_init, filter_step
from .em import ConvergenceMonitor, arhmm_params_from_star
from .model import NotFittedError, StarModel
from .io import FORMAT_VERSION, ModelFileError, load_model, read_metadata, save_model
from . import selection

__all__ = [
    'FeatureSpec', 'FeatureSpecError', 'StarParams', 'RawTransitionWeights', 'StarModel',
    'NotFittedError', 'TrajectoryError', 'OnlineFilter', 'FilterState', 'FilterResult',
    'filter_init', 'filter_step', 'TRANSITIONS', 'INITIAL_MODELS', 'register_transitions',
    'ConvergenceMonitor', 'arhmm_params_from_star', 'save_model', 'load_model',
    'read_metadata', 'ModelFileError', 'FORMAT_VERSION', 'selection',
]
