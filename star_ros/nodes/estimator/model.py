"""Loading and checking a model file (+ task spec) for the estimator nodes: one-line
StartupError reasons, used at start-up, on configure and on a runtime reload."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from star_ros.model import OnlineFilter

from ..runtime import StartupError, checked_phase_names, one_line


@dataclass
class LoadedModel:
    model: Any
    params: Any
    spec: Any
    phase_names: list
    K: int
    n: int
    m: int
    path: str
    spec_source: str
    info: dict = field(default_factory=dict)
    filter: Any = None          # OnlineFilter(params): precomputed once per loaded model


def load_for_estimation(model_file: str, task_spec: str = '', phase_names=()) -> LoadedModel:
    """Load and check a model (+ task spec) for the estimator; StartupError with one line."""
    from star_ros.taskspec import TaskSpecError, load_task_spec
    if not model_file:
        raise StartupError('parameter model_file is not set (--ros-args -p model_file:=MODEL.npz)')
    if os.path.isdir(model_file):
        raise StartupError(f'model file {model_file}: is a directory')
    if not os.path.isfile(model_file):
        raise StartupError(f'model file {model_file}: no such file')
    from star_ros.model import ModelFileError, load_model
    try:
        model = load_model(model_file)
    except ModelFileError as exc:  # its message is '<path>: <reason>'
        raise StartupError(f'model file {one_line(exc)}') from None
    except Exception as exc:
        raise StartupError(f'model file {model_file}: not a star_ros model '
                           f'({type(exc).__name__}: {one_line(exc)})') from None
    meta = model.metadata_
    try:
        if task_spec:
            spec = load_task_spec(task_spec)
            spec_source = task_spec
        elif meta.get('task_spec'):
            spec_source = f'{model_file} (metadata task_spec)'
            spec = load_task_spec(meta['task_spec'], source=spec_source)
        else:
            raise StartupError(f'model file {model_file} has no task_spec in its metadata; '
                               f'set the task_spec parameter')
        spec.require_complete()
    except TaskSpecError as exc:
        raise StartupError(one_line(exc)) from None
    params = model.params_
    K, n, m = params.n_phases, params.n_state, params.n_action
    if (n, m) != (spec.n_state, spec.n_action):
        raise StartupError(f'model file {model_file} has {n} state / {m} action dimensions but '
                           f'the task spec {spec_source} gives {spec.n_state} / {spec.n_action}')
    try:
        online = OnlineFilter(params)
        online.update(online.initial_state(), np.zeros(n), np.zeros(m))
    except Exception as exc:
        raise StartupError(f'model file {model_file}: the filter fails on a test step '
                           f'({one_line(exc)})') from None
    names = checked_phase_names(K, phase_names, meta.get('phase_names'), spec.phase_names)
    info = {'model_file': os.path.abspath(model_file), 'task': spec.task,
            'task_spec': spec_source, 'n_phases': K, 'n_state': n, 'n_action': m,
            'transitions': params.kind, 'phase_names': ','.join(names)}
    return LoadedModel(model, params, spec, names, K, n, m, model_file, spec_source, info, online)
