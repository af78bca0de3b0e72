"""Task specs (``config/<task>.yaml``): which message fields become the model's state and action.

``load_task_spec(path_or_dict)`` reads the YAML with ``yaml.safe_load``, validates every key
and returns a frozen :class:`TaskSpec`.  Errors are :class:`TaskSpecError` naming the file and
the key (``config/push.yaml: state[2].topic: ...``).  No rclpy here: the trainer, the demo and
the tests use it on machines without ROS.

The format is documented in the comments of ``config/push.yaml`` and in ``README.md``.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    'Channel', 'FieldDef', 'LabelSpec', 'TaskSpec', 'TaskSpecError', 'load_task_spec',
    'resolve_spec_path', 'field_def', 'MESSAGE_FIELDS', 'UNSTAMPED_TYPES',
    'JOINT_STATE', 'POSE_STAMPED', 'WRENCH_STAMPED', 'TWIST_STAMPED', 'ODOMETRY',
    'POINT_STAMPED', 'VECTOR3_STAMPED', 'FLOAT64_MULTI_ARRAY', 'FLOAT64',
    'POSE_FIELDS', 'JOINT_FIELDS', 'ANGLE_FIELDS',
]

from .spec_fields import (ANGLE_FIELDS, CHANNEL_TYPES, FLOAT64, FLOAT64_MULTI_ARRAY,  # noqa: F401
                          JOINT_FIELDS, JOINT_STATE, MESSAGE_FIELDS, ODOMETRY, POINT_STAMPED,
                          POSE_FIELDS, POSE_STAMPED, TWIST_STAMPED, UNSTAMPED_TYPES,
                          VECTOR3_STAMPED, WRENCH_STAMPED, FieldDef, field_def, field_list)

# Label messages: any type with an integer ``data`` field.
LABEL_TYPES = ('std_msgs/msg/Int32', 'std_msgs/msg/Int64', 'std_msgs/msg/UInt8',
               'std_msgs/msg/Int16', 'std_msgs/msg/Int8', 'std_msgs/msg/UInt32')
TOP_KEYS = ('task', 'version', 'step', 'topics', 'projections', 'state', 'action',
            'features', 'labels', 'model', 'control')   # control: read by star_ros.control
DYNAMICS = ('b_only', 'full')
TRANSITIONS = ('star', 'arhmm')


class TaskSpecError(ValueError):
    """An invalid task spec; the message names the file and the key."""


@dataclass(frozen=True)
class Channel:
    """One state or action dimension: ``topic``'s ``field`` (of ``joint`` / ``projection``)."""

    name: str
    topic: str
    field: str
    joint: str | None = None
    projection: str | None = None
    unwrap: bool = False
    index: int | None = None       # Float64MultiArray: element of ``data``
    setpoint: bool = False         # action only: a_t = value(t+1) - value(t)


@dataclass(frozen=True)
class LabelSpec:
    topic: str
    type: str


@dataclass(frozen=True)
class TaskSpec:
    task: str
    version: int
    trigger: str | None            # step per message on this topic, or
    period: float | None           # step per `period` seconds (exactly one is set)
    tolerance: float               # s
    episode_gap: float             # s
    topics: dict[str, str]         # relative topic name -> msgtype
    arrival_topics: frozenset      # topics stamped by their receive / log time (`stamp: arrival`)
    state: tuple[Channel, ...]
    action: tuple[Channel, ...]
    features: list                 # terms for FeatureSpec.from_terms
    projections: dict[str, dict[str, float]]
    labels: LabelSpec | None
    model: dict[str, Any]
    source: str = '<dict>'
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def state_names(self) -> list[str]:
        return [c.name for c in self.state]

    @property
    def action_names(self) -> list[str]:
        return [c.name for c in self.action]

    @property
    def n_state(self) -> int:
        return len(self.state)

    @property
    def n_action(self) -> int:
        return len(self.action)

    @property
    def setpoint_actions(self) -> bool:
        """True if an action is a set-point difference: step t is known only at step t+1."""
        return any(c.setpoint for c in self.action)

    @property
    def phase_names(self) -> list[str] | None:
        names = self.model.get('phase_names')
        return list(names) if names else None

    def all_topics(self) -> dict[str, str]:
        """Topics of the spec including the label topic (what the recorder records)."""
        out = dict(self.topics)
        if self.labels is not None:
            out[self.labels.topic] = self.labels.type
        return out

    def empty_projections(self) -> list[str]:
        """Projections used by a channel but without weights (to be filled in before use)."""
        used = {c.projection for c in (*self.state, *self.action) if c.projection}
        return sorted(p for p in used if not self.projections.get(p))

    def require_complete(self) -> None:
        """Raise if a used projection has no weights (e.g. mill.yaml's eigengrasp: ``{}``)."""
        empty = self.empty_projections()
        if empty:
            raise TaskSpecError(
                f'{self.source}: projections.{empty[0]}: no weights; fill them in '
                f'(star_ros.sim provides the eigengrasp) or use '
                f'TaskSpec.with_projections({{{empty[0]!r}: {{joint: weight}}}})')

    def with_projections(self, projections: Mapping[str, Mapping[str, float]]) -> 'TaskSpec':
        """A copy with the given projection weights set (validated like the file's)."""
        raw = copy.deepcopy(self.raw)
        raw.setdefault('projections', {})
        for name, weights in projections.items():
            raw['projections'][name] = {str(k): float(v) for k, v in dict(weights).items()}
        return load_task_spec(raw, source=self.source)

    def to_dict(self) -> dict:
        """A plain (JSON/YAML-serializable) dict that ``load_task_spec`` turns back into this spec."""
        return copy.deepcopy(self.raw)

    def feature_spec(self):
        """``FeatureSpec.from_terms(features, state_names)`` of the model package."""
        return _feature_spec(self.source, self.features, self.state_names)


def resolve_spec_path(spec: 'str | Path') -> Path:
    """A task spec path as given, or a shipped one by name (``push`` -> ``config/push.yaml``).

    Shipped specs are looked up in the package's installed share directory (colcon / pip)
    and next to the sources; a path that exists always wins.
    """
    path = Path(spec)
    if path.exists() or path.parent != Path('.') or not str(spec):
        return path
    name = path.name if path.suffix in ('.yaml', '.yml') else f'{path.name}.yaml'
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('star_ros')) / 'config' / name)
    except Exception:  # not installed through the ament index
        pass
    candidates.append(Path(__file__).resolve().parents[1] / 'config' / name)
    for c in candidates:
        if c.exists():
            return c
    return path


def _feature_spec(source: str, features: list, state_names: list):
    """The model package is the authority on feature terms."""
    from star_ros.model import FeatureSpec
    try:
        return FeatureSpec.from_terms(features, state_names)
    except ValueError as exc:
        raise _err(source, 'features', str(exc)) from exc


def _err(source: str, key: str, msg: str) -> TaskSpecError:
    return TaskSpecError(f'{source}: {key}: {msg}' if key else f'{source}: {msg}')


def _number(source, key, value, *, positive=False, nonneg=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _err(source, key, f'must be a number, not {value!r}')
    if positive and value <= 0:
        raise _err(source, key, f'must be > 0, not {value!r}')
    if nonneg and value < 0:
        raise _err(source, key, f'must be >= 0, not {value!r}')
    return float(value)


def _mapping(source, key, value) -> dict:
    if not isinstance(value, dict):
        raise _err(source, key, f'must be a mapping, not {type(value).__name__} {value!r}')
    return value


def _relative(source, key, name) -> str:
    if not isinstance(name, str) or not name:
        raise _err(source, key, f'must be a topic name, not {name!r}')
    if name.startswith('/') or name.startswith('~'):
        raise _err(source, key, f'topic names are relative (write {name.lstrip("/~")!r}, not '
                                f'{name!r}) so that remapping and namespaces work')
    return name


def load_task_spec(spec: 'str | Path | Mapping | TaskSpec', *, source: str | None = None) -> TaskSpec:
    """Load and validate a task spec from a YAML file, a dict (e.g. model metadata) or a TaskSpec."""
    if isinstance(spec, TaskSpec):
        return spec
    if isinstance(spec, (str, Path)):
        path = resolve_spec_path(spec)
        src = source or str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise TaskSpecError(f'{src}: cannot read task spec ({exc.strerror or exc})') from exc
        import yaml
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise TaskSpecError(f'{src}: not valid YAML ({str(exc).splitlines()[0]})') from exc
    elif isinstance(spec, Mapping):
        src = source or '<dict>'
        data = copy.deepcopy(dict(spec))
    else:
        raise TaskSpecError(f'{source or "<task spec>"}: expected a path or a dict, not '
                            f'{type(spec).__name__}')
    if not isinstance(data, dict):
        raise TaskSpecError(f'{src}: the task spec must be a YAML mapping, not {type(data).__name__}')
    return _validate(data, src)


def _validate(data: dict, src: str) -> TaskSpec:
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise _err(src, str(unknown[0]), f'unknown key (known: {", ".join(TOP_KEYS)})')
    for key in ('task', 'step', 'topics', 'state', 'action', 'features'):
        if key not in data:
            raise _err(src, key, 'missing (required)')
    task = data['task']
    if not isinstance(task, str) or not task:
        raise _err(src, 'task', f'must be a non-empty string, not {task!r}')
    version = data.get('version', 1)
    if version != 1:
        raise _err(src, 'version', f'unsupported version {version!r} (this star_ros reads 1)')
    topics, arrival = _topics(src, data)
    trigger, period, tolerance, episode_gap = _step(src, data, topics)
    projections = _projections(src, data)
    names_seen: dict[str, str] = {}
    state = _channels(src, data, 'state', topics, projections, names_seen)
    action = _channels(src, data, 'action', topics, projections, names_seen)
    state_names = [c.name for c in state]
    features = _features(src, data, state_names)
    return TaskSpec(task=task, version=int(version), trigger=trigger, period=period,
                    tolerance=tolerance, episode_gap=episode_gap, topics=topics,
                    arrival_topics=frozenset(arrival), state=state,
                    action=action, features=copy.deepcopy(features), projections=projections,
                    labels=_labels(src, data, topics), model=_model(src, data), source=src,
                    raw=data)


def _topics(src: str, data: dict) -> tuple[dict[str, str], set[str]]:
    topics_raw = _mapping(src, 'topics', data['topics'])
    if not topics_raw:
        raise _err(src, 'topics', 'no topics')
    topics: dict[str, str] = {}
    arrival: set[str] = set()
    for name, entry in topics_raw.items():
        key = f'topics.{name}'
        _relative(src, key, name)
        stamp = 'header'
        if isinstance(entry, str):
            msgtype = entry
        else:
            entry = _mapping(src, key, entry)
            extra = [k for k in entry if k not in ('type', 'stamp')]
            if extra:
                raise _err(src, f'{key}.{extra[0]}', 'unknown key (known: type, stamp)')
            if 'type' not in entry:
                raise _err(src, f'{key}.type', 'missing (required)')
            msgtype = entry['type']
            stamp = entry.get('stamp', 'header')
            if stamp not in ('header', 'arrival'):
                raise _err(src, f'{key}.stamp', f'must be header or arrival, not {stamp!r}')
        if msgtype not in CHANNEL_TYPES:
            raise _err(src, f'{key}.type', f'unsupported type {msgtype!r} '
                                           f'(supported: {", ".join(CHANNEL_TYPES)})')
        if msgtype in UNSTAMPED_TYPES and stamp != 'arrival':
            raise _err(src, f'{key}.stamp', f'{msgtype} has no header: set `stamp: arrival` to '
                                            f'stamp it with its receive time (the node clock '
                                            f'live, the log time in a bag), or publish a '
                                            f'stamped type')
        if stamp == 'arrival':
            arrival.add(name)
        topics[name] = msgtype
    return topics, arrival


def _step(src: str, data: dict, topics: dict) -> tuple:
    step = _mapping(src, 'step', data['step'])
    unknown = [k for k in step if k not in ('trigger', 'period', 'tolerance', 'episode_gap')]
    if unknown:
        raise _err(src, f'step.{unknown[0]}', 'unknown key (known: trigger, period, tolerance, '
                                              'episode_gap)')
    trigger = step.get('trigger')
    period = step.get('period')
    if (trigger is None) == (period is None):
        raise _err(src, 'step', 'set exactly one of `trigger: <topic>` or `period: <seconds>`')
    if trigger is not None:
        _relative(src, 'step.trigger', trigger)
        if trigger not in topics:
            raise _err(src, 'step.trigger', f'{trigger!r} is not in topics ({", ".join(topics)})')
    if period is not None:
        period = _number(src, 'step.period', period, positive=True)
    tolerance = _number(src, 'step.tolerance', step.get('tolerance', 0.0), nonneg=True)
    episode_gap = _number(src, 'step.episode_gap', step.get('episode_gap', 1.0), positive=True)
    if period is not None and episode_gap <= period:
        raise _err(src, 'step.episode_gap', f'must exceed step.period ({period} s)')
    return trigger, period, tolerance, episode_gap


def _projections(src: str, data: dict) -> dict[str, dict[str, float]]:
    projections: dict[str, dict[str, float]] = {}
    for pname, weights in _mapping(src, 'projections', data.get('projections') or {}).items():
        key = f'projections.{pname}'
        weights = _mapping(src, key, weights if weights is not None else {})
        projections[str(pname)] = {}
        for joint, w in weights.items():
            projections[str(pname)][str(joint)] = _number(src, f'{key}.{joint}', w)
    return projections


def _channels(src: str, data: dict, section: str, topics: dict, projections: dict,
              names_seen: dict) -> tuple[Channel, ...]:
    """The state or action channels; ``names_seen`` (name -> key) spans both sections."""
    items = data[section]
    if not isinstance(items, list) or not items:
        raise _err(src, section, 'must be a non-empty list of channels')
    out = []
    for i, item in enumerate(items):
        key = f'{section}[{i}]'
        item = _mapping(src, key, item)
        allowed = ('name', 'topic', 'field', 'joint', 'projection', 'unwrap', 'index',
                   'setpoint')
        extra = [k for k in item if k not in allowed]
        if extra:
            raise _err(src, f'{key}.{extra[0]}', f'unknown key (known: {", ".join(allowed)})')
        for req in ('name', 'topic', 'field'):
            if req not in item:
                raise _err(src, f'{key}.{req}', 'missing (required)')
        name = item['name']
        if not isinstance(name, str) or not name:
            raise _err(src, f'{key}.name', f'must be a non-empty string, not {name!r}')
        if name in names_seen:
            raise _err(src, f'{key}.name', f'{name!r} is already used by {names_seen[name]}')
        names_seen[name] = key
        topic = item['topic']
        if topic not in topics:
            raise _err(src, f'{key}.topic', f'{topic!r} is not in topics ({", ".join(topics)})')
        msgtype = topics[topic]
        fld = item['field']
        joint, projection = item.get('joint'), item.get('projection')
        index = item.get('index')
        for flag in ('unwrap', 'setpoint'):
            if not isinstance(item.get(flag, False), bool):
                raise _err(src, f'{key}.{flag}', f'must be true or false, not {item[flag]!r}')
        unwrap, setpoint = item.get('unwrap', False), item.get('setpoint', False)
        if setpoint and section != 'action':
            raise _err(src, f'{key}.setpoint', 'only for action channels (a_t = value(t+1) '
                                               '- value(t) of a set-point topic)')
        fdef = MESSAGE_FIELDS[msgtype].get(fld) if isinstance(fld, str) else None
        if fdef is None:
            raise _err(src, f'{key}.field', f'{fld!r} is not a field of {msgtype} '
                                            f'(one of {field_list(msgtype)})')
        if msgtype != JOINT_STATE and (joint is not None or projection is not None):
            raise _err(src, f'{key}.joint' if joint is not None else f'{key}.projection',
                       f'only for {JOINT_STATE} topics; {topic} is {msgtype}')
        if fdef.kind != 'index' and index is not None:
            raise _err(src, f'{key}.index', f'only for {FLOAT64_MULTI_ARRAY} topics; '
                                            f'{topic} is {msgtype}')
        if unwrap and fdef.kind != 'angle':
            raise _err(src, f'{key}.unwrap', f'only for angles ({", ".join(ANGLE_FIELDS)})')
        if fdef.kind == 'joint':
            if (joint is None) == (projection is None):
                raise _err(src, key, f'a {JOINT_STATE} channel needs exactly one of '
                                     f'`joint: NAME` or `projection: NAME`')
            if joint is not None and (not isinstance(joint, str) or not joint):
                raise _err(src, f'{key}.joint', f'must be a joint name, not {joint!r}')
            if projection is not None and projection not in projections:
                raise _err(src, f'{key}.projection', f'{projection!r} is not in projections '
                                                     f'({", ".join(projections) or "none"})')
        elif fdef.kind == 'index':
            if isinstance(index, bool) or not isinstance(index, int) or index < 0:
                raise _err(src, f'{key}.index', f'a {msgtype} channel needs `index: N` '
                                                f'(an integer >= 0), not {index!r}')
        out.append(Channel(name, topic, fld, joint, projection, unwrap, index,
                           setpoint))
    return tuple(out)


def _features(src: str, data: dict, state_names: list) -> list:
    """Passed through to FeatureSpec.from_terms; the names are checked here."""
    features = data['features']
    if not isinstance(features, list) or not features:
        raise _err(src, 'features', 'must be a non-empty list of terms')
    for i, term in enumerate(features):
        key = f'features[{i}]'
        if isinstance(term, str):
            if term != 'bias' and term not in state_names:
                raise _err(src, key, f'{term!r} is neither `bias` nor a state name')
            continue
        if not isinstance(term, dict) or len(term) != 1:
            raise _err(src, key, f'a term is `bias`, a state name or a one-key mapping '
                                 f'like {{diff: [a, b]}}, not {term!r}')
        (kind, arg), = term.items()
        if kind in ('state', 'diff'):
            names = [arg] if isinstance(arg, str) else arg
            if not isinstance(names, list) or not names:
                raise _err(src, f'{key}.{kind}', f'must name state dimensions, not {arg!r}')
            for n in names:
                if n not in state_names:
                    raise _err(src, f'{key}.{kind}', f'{n!r} is not a state name '
                                                     f'({", ".join(state_names)})')
            if kind == 'diff' and len(names) != 2:
                raise _err(src, f'{key}.diff', f'needs exactly two state names, not {arg!r}')
    _feature_spec(src, features, state_names)
    return features


def _labels(src: str, data: dict, topics: dict) -> LabelSpec | None:
    labels = None
    if data.get('labels') is not None:
        lab = _mapping(src, 'labels', data['labels'])
        extra = [k for k in lab if k not in ('topic', 'type')]
        if extra:
            raise _err(src, f'labels.{extra[0]}', 'unknown key (known: topic, type)')
        if 'topic' not in lab:
            raise _err(src, 'labels.topic', 'missing (required)')
        _relative(src, 'labels.topic', lab['topic'])
        if lab['topic'] in topics:
            raise _err(src, 'labels.topic', f'{lab["topic"]!r} is also an input topic')
        ltype = lab.get('type', 'std_msgs/msg/Int32')
        if ltype not in LABEL_TYPES:
            raise _err(src, 'labels.type', f'unsupported type {ltype!r} (an integer std_msgs type: '
                                           f'{", ".join(LABEL_TYPES)})')
        labels = LabelSpec(lab['topic'], ltype)
    return labels


def _model(src: str, data: dict) -> dict:
    model = dict(_mapping(src, 'model', data.get('model') or {}))
    if 'n_phases' in model:
        k = model['n_phases']
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise _err(src, 'model.n_phases', f'must be an integer >= 1, not {k!r}')
    if 'dynamics' in model and model['dynamics'] not in DYNAMICS:
        raise _err(src, 'model.dynamics', f'must be one of {", ".join(DYNAMICS)}, '
                                          f'not {model["dynamics"]!r}')
    if 'transitions' in model and model['transitions'] not in TRANSITIONS:
        raise _err(src, 'model.transitions', f'must be one of {", ".join(TRANSITIONS)}, '
                                             f'not {model["transitions"]!r}')
    if 'phase_names' in model:
        pn = model['phase_names']
        if not isinstance(pn, list) or not all(isinstance(x, str) and x for x in pn):
            raise _err(src, 'model.phase_names', f'must be a list of names, not {pn!r}')
        if len(set(pn)) != len(pn):
            raise _err(src, 'model.phase_names', f'names repeat: {pn!r}')
        if 'n_phases' in model and len(pn) != model['n_phases']:
            raise _err(src, 'model.phase_names', f'{len(pn)} names for n_phases = '
                                                 f'{model["n_phases"]}')
    return model
