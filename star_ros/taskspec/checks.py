"""Task spec validation, one section at a time (``topics``, ``step``, ``projections``,
``labels``, ``model``), with the checks of ``validators``.  Every error is a
:class:`TaskSpecError` naming the file and the key.  The channels (``state``, ``action``) and ``features`` are
checked in ``channels``; ``spec.load_task_spec`` puts the sections together.
"""
from __future__ import annotations

from dataclasses import dataclass

from .fields import CHANNEL_TYPES, UNSTAMPED_TYPES
from .validators import (check_integer, check_known_keys, check_mapping, check_number,
                         check_relative, spec_error)

__all__ = ['DYNAMICS', 'LABEL_TYPES', 'LabelSpec', 'TRANSITIONS', 'read_labels', 'read_model',
           'read_projections', 'read_step', 'read_topics']

# Label messages: any type with an integer ``data`` field.
LABEL_TYPES = ('std_msgs/msg/Int32', 'std_msgs/msg/Int64', 'std_msgs/msg/UInt8',
               'std_msgs/msg/Int16', 'std_msgs/msg/Int8', 'std_msgs/msg/UInt32')
DYNAMICS = ('b_only', 'full')
TRANSITIONS = ('star', 'arhmm')


@dataclass(frozen=True)
class LabelSpec:
    topic: str
    type: str


def read_topics(src: str, data: dict) -> tuple[dict[str, str], set[str]]:
    topics_raw = check_mapping(src, 'topics', data['topics'])
    if not topics_raw:
        raise spec_error(src, 'topics', 'no topics')
    topics: dict[str, str] = {}
    arrival: set[str] = set()
    for name, entry in topics_raw.items():
        key = f'topics.{name}'
        check_relative(src, key, name)
        stamp = 'header'
        if isinstance(entry, str):
            msgtype = entry
        else:
            entry = check_mapping(src, key, entry)
            check_known_keys(src, f'{key}.', entry, ('type', 'stamp'))
            if 'type' not in entry:
                raise spec_error(src, f'{key}.type', 'missing (required)')
            msgtype = entry['type']
            stamp = entry.get('stamp', 'header')
            if stamp not in ('header', 'arrival'):
                raise spec_error(src, f'{key}.stamp', f'must be header or arrival, not {stamp!r}')
        if msgtype not in CHANNEL_TYPES:
            raise spec_error(src, f'{key}.type', f'unsupported type {msgtype!r} '
                                                 f'(supported: {", ".join(CHANNEL_TYPES)})')
        if msgtype in UNSTAMPED_TYPES and stamp != 'arrival':
            raise spec_error(src, f'{key}.stamp',
                             f'{msgtype} has no header: set `stamp: arrival` to '
                             f'stamp it with its receive time (the node clock '
                             f'live, the log time in a bag), or publish a '
                             f'stamped type')
        if stamp == 'arrival':
            arrival.add(name)
        topics[name] = msgtype
    return topics, arrival


def read_step(src: str, data: dict, topics: dict) -> tuple:
    step = check_mapping(src, 'step', data['step'])
    check_known_keys(src, 'step.', step, ('trigger', 'period', 'tolerance', 'episode_gap'))
    trigger = step.get('trigger')
    period = step.get('period')
    if (trigger is None) == (period is None):
        raise spec_error(src, 'step',
                         'set exactly one of `trigger: <topic>` or `period: <seconds>`')
    if trigger is not None:
        check_relative(src, 'step.trigger', trigger)
        if trigger not in topics:
            raise spec_error(src, 'step.trigger',
                             f'{trigger!r} is not in topics ({", ".join(topics)})')
    if period is not None:
        period = check_number(src, 'step.period', period, positive=True)
    tolerance = check_number(src, 'step.tolerance', step.get('tolerance', 0.0), nonneg=True)
    episode_gap = check_number(src, 'step.episode_gap', step.get('episode_gap', 1.0), positive=True)
    if period is not None and episode_gap <= period:
        raise spec_error(src, 'step.episode_gap', f'must exceed step.period ({period} s)')
    return trigger, period, tolerance, episode_gap


def read_projections(src: str, data: dict) -> dict[str, dict[str, float]]:
    projections: dict[str, dict[str, float]] = {}
    for pname, weights in check_mapping(src, 'projections', data.get('projections') or {}).items():
        key = f'projections.{pname}'
        weights = check_mapping(src, key, weights if weights is not None else {})
        projections[str(pname)] = {}
        for joint, w in weights.items():
            projections[str(pname)][str(joint)] = check_number(src, f'{key}.{joint}', w)
    return projections


def read_labels(src: str, data: dict, topics: dict) -> LabelSpec | None:
    labels = None
    if data.get('labels') is not None:
        lab = check_mapping(src, 'labels', data['labels'])
        check_known_keys(src, 'labels.', lab, ('topic', 'type'))
        if 'topic' not in lab:
            raise spec_error(src, 'labels.topic', 'missing (required)')
        check_relative(src, 'labels.topic', lab['topic'])
        if lab['topic'] in topics:
            raise spec_error(src, 'labels.topic', f'{lab["topic"]!r} is also an input topic')
        ltype = lab.get('type', 'std_msgs/msg/Int32')
        if ltype not in LABEL_TYPES:
            raise spec_error(src, 'labels.type',
                             f'unsupported type {ltype!r} (an integer std_msgs type: '
                             f'{", ".join(LABEL_TYPES)})')
        labels = LabelSpec(lab['topic'], ltype)
    return labels


def read_model(src: str, data: dict) -> dict:
    model = dict(check_mapping(src, 'model', data.get('model') or {}))
    if 'n_phases' in model:
        check_integer(src, 'model.n_phases', model['n_phases'])
    if 'dynamics' in model and model['dynamics'] not in DYNAMICS:
        raise spec_error(src, 'model.dynamics', f'must be one of {", ".join(DYNAMICS)}, '
                                                f'not {model["dynamics"]!r}')
    if 'transitions' in model and model['transitions'] not in TRANSITIONS:
        raise spec_error(src, 'model.transitions', f'must be one of {", ".join(TRANSITIONS)}, '
                                                   f'not {model["transitions"]!r}')
    if 'phase_names' in model:
        pn = model['phase_names']
        if not isinstance(pn, list) or not all(isinstance(x, str) and x for x in pn):
            raise spec_error(src, 'model.phase_names', f'must be a list of names, not {pn!r}')
        if len(set(pn)) != len(pn):
            raise spec_error(src, 'model.phase_names', f'names repeat: {pn!r}')
        if 'n_phases' in model and len(pn) != model['n_phases']:
            raise spec_error(src, 'model.phase_names', f'{len(pn)} names for n_phases = '
                                                       f'{model["n_phases"]}')
    return model
