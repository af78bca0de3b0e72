"""STAR model core: phase-switching affine Gaussian dynamics with state-dependent (STAR) or
state-independent (ARHMM) phase transitions, EM learning and an online filter.

Pure numpy/scipy; never imports rclpy.  See ``docs/architecture.md`` for the contract::

    from star_ros.model import (FeatureSpec, StarModel, StarParams, FilterState, FilterResult,
                                filter_init, filter_step, save_model, load_model, ModelFileError)
"""
from .features import FeatureSpec, FeatureSpecError
from .params import StarParams
from .data import TrajectoryError
from .inference import FilterResult, FilterState, filter_init, filter_step
from .em import ConvergenceMonitor, arhmm_params_from_star
from .model import NotFittedError, StarModel
from .io import FORMAT_VERSION, ModelFileError, load_model, read_metadata, save_model
from . import selection

__all__ = [
    'FeatureSpec', 'FeatureSpecError', 'StarParams', 'StarModel', 'NotFittedError',
    'TrajectoryError', 'FilterState', 'FilterResult', 'filter_init', 'filter_step',
    'ConvergenceMonitor', 'arhmm_params_from_star', 'save_model', 'load_model',
    'read_metadata', 'ModelFileError', 'FORMAT_VERSION', 'selection',
]
