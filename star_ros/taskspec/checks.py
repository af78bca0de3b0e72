"""Task spec validation, one section at a time (``topics``, ``step``, ``projections``,
``labels``, ``model``), with the checks of ``validators``.  Every error is a
:class:`TaskSpecError` naming the file and the key.  The channels (``state``, ``action``) and ``features`` are
checked in ``channels``; ``spec.load_task_spec`` puts the sections together.
"""
from __future__ import annotations

from dataclasses import dataclass

from .fields import CHANNEL_TYPES, UNSTAMPED_TYPES
from .validators import (check_integer, check_known_keys, check_mapping, check_number,
                         check_relative, short, spec_error)

__all__ = ['DYNAMICS', 'FRAME_MISMATCH', 'FrameCheck', 'LABEL_TYPES', 'LabelSpec', 'MAX_PHASES',
           'TRANSITIONS', 'read_episode_marker', 'read_labels', 'read_model', 'read_projections',
           'read_step', 'read_topics']

# Label messages: any type with an integer ``data`` field.
LABEL_TYPES = ('std_msgs/msg/Int32', 'std_msgs/msg/Int64', 'std_msgs/msg/UInt8',
               'std_msgs/msg/Int16', 'std_msgs/msg/Int8', 'std_msgs/msg/UInt32')
DYNAMICS = ('b_only', 'full')
TRANSITIONS = ('star', 'arhmm')
# bounds of the step (s): a step at most every millisecond (1 kHz) and at least every hour;
# an episode gap of at most a day; phases a fit and a filter handle
MIN_PERIOD, MAX_PERIOD, MAX_GAP, MAX_PHASES = 1e-3, 3600.0, 86400.0, 64


@dataclass(frozen=True)
class LabelSpec:
    topic: str
    type: str


FRAME_MISMATCH = ('warn', 'skip')
TOPIC_KEYS = ('type', 'stamp', 'frame', 'frame_mismatch')


@dataclass(frozen=True)
class FrameCheck:
    """The frame a topic's messages must be in (``header.frame_id``), and what a message in
    another frame gets: counted and used (``warn``) or counted and skipped (``skip``)."""
    frame: str
    mismatch: str = 'warn'


def _topic_type(src: str, key: str, msgtype, stamp: str) -> str:
    """A type the spec can read: the common ones, or any installed type (a header-less type
    only with ``stamp: arrival``)."""
    from .paths import has_header, known_type
    if not isinstance(msgtype, str) or msgtype.count('/') != 2:
        raise spec_error(src, f'{key}.type', f'must be a message type like '
                                             f'geometry_msgs/msg/WrenchStamped, not {msgtype!r}')
    if msgtype not in CHANNEL_TYPES and not known_type(msgtype):
        raise spec_error(src, f'{key}.type', f'{msgtype} is not an installed message type (no '
                                             f'.msg definition found in the ament index)')
    unstamped = msgtype in UNSTAMPED_TYPES or (msgtype not in CHANNEL_TYPES
                                               and not has_header(msgtype))
    if unstamped and stamp != 'arrival':
        raise spec_error(src, f'{key}.stamp',
                         f'{msgtype} has no header: set `stamp: arrival` to '
                         f'stamp it with its receive time (the node clock '
                         f'live, the log time in a bag), or publish a '
                         f'stamped type')
    return msgtype


def _frame_check(src: str, key: str, entry: dict, stamp: str) -> FrameCheck | None:
    if 'frame' not in entry:
        if 'frame_mismatch' in entry:
            raise spec_error(src, f'{key}.frame_mismatch', 'needs `frame: NAME` beside it')
        return None
    frame, mode = entry['frame'], entry.get('frame_mismatch', 'warn')
    if not isinstance(frame, str) or not frame:
        raise spec_error(src, f'{key}.frame', f'must be a frame name, not {frame!r}')
    if stamp == 'arrival':
        raise spec_error(src, f'{key}.frame', 'a topic stamped on arrival has no header, so '
                                              'no frame_id to check')
    if mode not in FRAME_MISMATCH:
        raise spec_error(src, f'{key}.frame_mismatch', f'must be warn or skip, not {mode!r}')
    return FrameCheck(frame, mode)


def read_topics(src: str, data: dict) -> tuple[dict[str, str], set[str], dict]:
    """(topic -> type, topics stamped on arrival, topic -> FrameCheck)."""
    topics_raw = check_mapping(src, 'topics', data['topics'])
    if not topics_raw:
        raise spec_error(src, 'topics', 'no topics')
    topics: dict[str, str] = {}
    arrival: set[str] = set()
    frames: dict[str, FrameCheck] = {}
    for name, entry in topics_raw.items():
        key = f'topics.{short(name) if not isinstance(name, str) else name}'
        check_relative(src, key, name)
        if isinstance(entry, str):
            entry = {'type': entry}
        entry = check_mapping(src, key, entry)
        extra = [k for k in entry if k not in TOPIC_KEYS]
        if extra:
            raise spec_error(src, f'{key}.{extra[0]}', f'unknown key (known: {", ".join(TOPIC_KEYS)})')
        if 'type' not in entry:
            raise spec_error(src, f'{key}.type', 'missing (required)')
        stamp = entry.get('stamp', 'header')
        if stamp not in ('header', 'arrival'):
            raise spec_error(src, f'{key}.stamp', f'must be header or arrival, not {stamp!r}')
        topics[name] = _topic_type(src, key, entry['type'], stamp)
        if stamp == 'arrival':
            arrival.add(name)
        check = _frame_check(src, key, entry, stamp)
        if check is not None:
            frames[name] = check
    return topics, arrival, frames


def read_step(src: str, data: dict, topics: dict) -> tuple:
    step = check_mapping(src, 'step', data['step'])
    check_known_keys(src, 'step.', step, ('trigger', 'period', 'tolerance', 'episode_gap',
                                          'episode_marker'))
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
        period = check_number(src, 'step.period', period, low=MIN_PERIOD, high=MAX_PERIOD)
    episode_gap = check_number(src, 'step.episode_gap', step.get('episode_gap', 1.0),
                               positive=True, high=MAX_GAP)
    tolerance = check_number(src, 'step.tolerance', step.get('tolerance', 0.0), nonneg=True,
                             high=MAX_PERIOD)
    if period is not None and episode_gap <= period:
        raise spec_error(src, 'step.episode_gap', f'must exceed step.period ({period} s)')
    if tolerance >= episode_gap:
        raise spec_error(src, 'step.tolerance', f'must be below step.episode_gap '
                                                f'({episode_gap} s)')
    return trigger, period, tolerance, episode_gap


def read_episode_marker(src: str, data: dict, topics: dict) -> tuple[str, str] | None:
    """``step.episode_marker: {topic: NAME, type: TYPE}``: a message on it ends the current
    episode (its waiting steps are released) and the next step starts a new one."""
    marker = data['step'].get('episode_marker')
    if marker is None:
        return None
    key = 'step.episode_marker'
    marker = check_mapping(src, key, marker)
    extra = [k for k in marker if k not in ('topic', 'type')]
    if extra:
        raise spec_error(src, f'{key}.{extra[0]}', 'unknown key (known: topic, type)')
    for req in ('topic', 'type'):
        if req not in marker:
            raise spec_error(src, f'{key}.{req}', 'missing (required)')
    topic = check_relative(src, f'{key}.topic', marker['topic'])
    if topic in topics:
        raise spec_error(src, f'{key}.topic', f'{topic!r} is also an input topic')
    from .paths import known_type
    if not isinstance(marker['type'], str) or not known_type(marker['type']):
        raise spec_error(src, f'{key}.type', f'{marker["type"]!r} is not an installed message '
                                             f'type')
    return topic, marker['type']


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


def _check_dynamics_groups(src: str, groups, state_names) -> None:
    """model.dynamics_groups: a list of {name, states, across_phases, dynamics} over the
    spec's state names (star_ros/model/components/dynamics_groups.py)."""
    from ..model.components.dynamics_groups import resolve_groups
    if not isinstance(groups, list):
        raise spec_error(src, 'model.dynamics_groups', f'must be a list of groups, not {groups!r}')
    try:
        resolve_groups(groups, len(state_names), state_names, 'b_only')
    except ValueError as exc:
        where, _, why = str(exc).partition(': ')
        raise spec_error(src, 'model.' + where, why) from None


def read_model(src: str, data: dict) -> dict:
    model = dict(check_mapping(src, 'model', data.get('model') or {}))
    if 'n_phases' in model:
        check_integer(src, 'model.n_phases', model['n_phases'], maximum=MAX_PHASES)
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
    if 'sticky' in model:
        kappa = model['sticky']
        if isinstance(kappa, bool) or not isinstance(kappa, (int, float)) or kappa < 0:
            raise spec_error(src, 'model.sticky', f'must be a number >= 0, not {kappa!r}')
    if 'dynamics_groups' in model:
        _check_dynamics_groups(src, model['dynamics_groups'],
                               [c.get('name') for c in data.get('state') or []])
    return model
