"""Task spec validation, one section at a time (``topics``, ``step``, ``projections``,
``labels``, ``model``), and the checks they share.  Every error is a :class:`TaskSpecError`
naming the file and the key.  The channels (``state``, ``action``) and ``features`` are
checked in ``channels``; ``spec.load_task_spec`` puts the sections together.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .fields import CHANNEL_TYPES, UNSTAMPED_TYPES

__all__ = ['DYNAMICS', 'LABEL_TYPES', 'LabelSpec', 'TRANSITIONS', 'TaskSpecError', 'check_mapping',
           'check_number', 'check_relative', 'read_labels', 'read_model', 'read_projections',
           'read_step', 'read_topics', 'spec_error']

# Label messages: any type with an integer ``data`` field.
LABEL_TYPES = ('std_msgs/msg/Int32', 'std_msgs/msg/Int64', 'std_msgs/msg/UInt8',
               'std_msgs/msg/Int16', 'std_msgs/msg/Int8', 'std_msgs/msg/UInt32')
DYNAMICS = ('b_only', 'full')
TRANSITIONS = ('star', 'arhmm')


class TaskSpecError(ValueError):
    """An invalid task spec; the message names the file and the key."""


@dataclass(frozen=True)
class LabelSpec:
    topic: str
    type: str


def spec_error(source: str, key: str, msg: str) -> TaskSpecError:
    return TaskSpecError(f'{source}: {key}: {msg}' if key else f'{source}: {msg}')


def check_number(source, key, value, *, positive=False, nonneg=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise spec_error(source, key, f'must be a number, not {value!r}')
    if positive and value <= 0:
        raise spec_error(source, key, f'must be > 0, not {value!r}')
    if nonneg and value < 0:
        raise spec_error(source, key, f'must be >= 0, not {value!r}')
    return float(value)


def check_mapping(source, key, value) -> dict:
    if not isinstance(value, dict):
        raise spec_error(source, key, f'must be a mapping, not {type(value).__name__} {value!r}')
    return value


def check_relative(source, key, name) -> str:
    if not isinstance(name, str) or not name:
        raise spec_error(source, key, f'must be a topic name, not {name!r}')
    if name.startswith('/') or name.startswith('~'):
        raise spec_error(source, key, f'topic names are relative (write {name.lstrip("/~")!r}, not '
                                      f'{name!r}) so that remapping and namespaces work')
    return name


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
            extra = [k for k in entry if k not in ('type', 'stamp')]
            if extra:
                raise spec_error(src, f'{key}.{extra[0]}', 'unknown key (known: type, stamp)')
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
    unknown = [k for k in step if k not in ('trigger', 'period', 'tolerance', 'episode_gap')]
    if unknown:
        raise spec_error(src, f'step.{unknown[0]}',
                         'unknown key (known: trigger, period, tolerance, episode_gap)')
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
        extra = [k for k in lab if k not in ('topic', 'type')]
        if extra:
            raise spec_error(src, f'labels.{extra[0]}', 'unknown key (known: topic, type)')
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
        k = model['n_phases']
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise spec_error(src, 'model.n_phases', f'must be an integer >= 1, not {k!r}')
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
