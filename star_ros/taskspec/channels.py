"""Task spec validation of the channels (``state``, ``action``: which message field becomes
which dimension) and of the ``features`` terms over the state names.  Errors name the file
and the key (``config/push.yaml: state[2].topic: ...``).
"""
from __future__ import annotations

from dataclasses import dataclass

from .validators import check_known_keys, check_mapping, short as _short, spec_error
from .fields import (ANGLE_FIELDS, FLOAT64_MULTI_ARRAY, JOINT_STATE, MESSAGE_FIELDS, field_def,
                     field_list)

MAX_INDEX = 1 << 20          # a Float64MultiArray channel index (a million values)

__all__ = ['Channel', 'feature_spec_of', 'read_channels', 'read_features']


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


def read_channels(src: str, data: dict, section: str, topics: dict, projections: dict,
                  names_seen: dict) -> tuple[Channel, ...]:
    """The state or action channels; ``names_seen`` (name -> key) spans both sections."""
    items = data[section]
    if not isinstance(items, list) or not items:
        raise spec_error(src, section, 'must be a non-empty list of channels')
    out = []
    for i, item in enumerate(items):
        out.append(_channel(src, f'{section}[{i}]', item, section, topics, projections,
                            names_seen))
    return tuple(out)


def _channel(src: str, key: str, item, section: str, topics: dict, projections: dict,
             names_seen: dict) -> Channel:
    """Channel ``key`` (``state[2]``): its keys, name, topic and flags, then its field."""
    item = check_mapping(src, key, item)
    allowed = ('name', 'topic', 'field', 'joint', 'projection', 'unwrap', 'index',
               'setpoint')
    check_known_keys(src, f'{key}.', item, allowed)
    for req in ('name', 'topic', 'field'):
        if req not in item:
            raise spec_error(src, f'{key}.{req}', 'missing (required)')
    name = item['name']
    if not isinstance(name, str) or not name:
        raise spec_error(src, f'{key}.name', f'must be a non-empty string, not {name!r}')
    if name in names_seen:
        raise spec_error(src, f'{key}.name', f'{name!r} is already used by {names_seen[name]}')
    names_seen[name] = key
    topic = item['topic']
    if not isinstance(topic, str) or topic not in topics:
        raise spec_error(src, f'{key}.topic', f'{_short(topic)} is not in topics '
                                              f'({", ".join(topics)})')
    for flag in ('unwrap', 'setpoint'):
        if not isinstance(item.get(flag, False), bool):
            raise spec_error(src, f'{key}.{flag}', f'must be true or false, not {item[flag]!r}')
    unwrap, setpoint = item.get('unwrap', False), item.get('setpoint', False)
    if setpoint and section != 'action':
        raise spec_error(src, f'{key}.setpoint', 'only for action channels (a_t = value(t+1) '
                                                 '- value(t) of a set-point topic)')
    chan = Channel(name, topic, item['field'], item.get('joint'), item.get('projection'),
                   unwrap, item.get('index'), setpoint)
    _check_field(src, key, chan, topics[topic], projections)
    return chan


def _check_field(src: str, key: str, chan: Channel, msgtype: str, projections: dict) -> None:
    """The channel's field is one of ``msgtype``'s; joint / projection / index / unwrap fit
    the field's kind."""
    topic, fld, joint, projection = chan.topic, chan.field, chan.joint, chan.projection
    index, unwrap = chan.index, chan.unwrap
    if not isinstance(fld, str) or not fld:
        raise spec_error(src, f'{key}.field', f'must be a field name or path, not {_short(fld)}')
    fdef = MESSAGE_FIELDS.get(msgtype, {}).get(fld)
    if fdef is None:
        fdef = _path_field(src, key, msgtype, fld)
    if msgtype != JOINT_STATE and (joint is not None or projection is not None):
        raise spec_error(src, f'{key}.joint' if joint is not None else f'{key}.projection',
                         f'only for {JOINT_STATE} topics; {topic} is {msgtype}')
    if fdef.kind != 'index' and index is not None:
        raise spec_error(src, f'{key}.index', f'only for {FLOAT64_MULTI_ARRAY} topics; '
                                              f'{topic} is {msgtype}')
    if unwrap and fdef.kind != 'angle':
        raise spec_error(src, f'{key}.unwrap', f'only for angles ({", ".join(ANGLE_FIELDS)})')
    if fdef.kind == 'joint':
        if (joint is None) == (projection is None):
            raise spec_error(src, key, f'a {JOINT_STATE} channel needs exactly one of '
                                       f'`joint: NAME` or `projection: NAME`')
        if joint is not None and (not isinstance(joint, str) or not joint):
            raise spec_error(src, f'{key}.joint', f'must be a joint name, not {joint!r}')
        if projection is not None and (not isinstance(projection, str)
                                       or projection not in projections):
            raise spec_error(src, f'{key}.projection', f'{_short(projection)} is not in '
                                                       f'projections '
                                                       f'({", ".join(projections) or "none"})')
    elif fdef.kind == 'index':
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= MAX_INDEX:
            raise spec_error(src, f'{key}.index', f'a {msgtype} channel needs `index: N` '
                                                  f'(an integer in [0, {MAX_INDEX}]), not '
                                                  f'{_short(index)}')


def _path_field(src: str, key: str, msgtype: str, fld):
    """A field that the common types' short names do not cover: its path through the
    installed definition (``wrench.force.x``, ``position[3]``)."""
    from .paths import FieldPathError
    if msgtype == JOINT_STATE:
        raise spec_error(src, f'{key}.field', f'{fld!r}: a {JOINT_STATE} channel reads '
                                              f'position, velocity or effort with `joint: NAME`')
    try:
        return field_def(msgtype, fld)
    except FieldPathError as exc:
        short = field_list(msgtype)
        raise spec_error(src, f'{key}.field', f'{fld!r} is not a field of {msgtype} '
                         + (f'(one of {short}, or a full path: {exc})' if short
                            else f'({exc})')) from None


def read_features(src: str, data: dict, state_names: list) -> list:
    """Passed through to FeatureSpec.from_terms; the names of ``state``/``diff`` terms are
    checked here, the other terms (``abs``, ``norm``, ``project``) by the model package, whose
    errors name the term the same way (``features[3]: ...``)."""
    features = data['features']
    if not isinstance(features, list) or not features:
        raise spec_error(src, 'features', 'must be a non-empty list of terms')
    for i, term in enumerate(features):
        key = f'features[{i}]'
        if isinstance(term, str):
            if term != 'bias' and term not in state_names:
                raise spec_error(src, key, f'{term!r} is neither `bias` nor a state name')
            continue
        if not isinstance(term, dict) or len(term) != 1:
            raise spec_error(src, key, f'a term is `bias`, a state name or a one-key mapping '
                                       f'like {{diff: [a, b]}}, not {term!r}')
        (kind, arg), = term.items()
        if kind in ('state', 'diff'):
            names = [arg] if isinstance(arg, str) else arg
            if not isinstance(names, list) or not names:
                raise spec_error(src, f'{key}.{kind}', f'must name state dimensions, not {arg!r}')
            for n in names:
                if n not in state_names:
                    raise spec_error(src, f'{key}.{kind}', f'{n!r} is not a state name '
                                                           f'({", ".join(state_names)})')
            if kind == 'diff' and len(names) != 2:
                raise spec_error(src, f'{key}.diff', f'needs exactly two state names, not {arg!r}')
    feature_spec_of(src, features, state_names)
    return features


def feature_spec_of(source: str, features: list, state_names: list):
    """The model package is the authority on feature terms."""
    from star_ros.model import FeatureSpec, FeatureSpecError
    try:
        return FeatureSpec.from_terms(features, state_names)
    except FeatureSpecError as exc:      # its message starts with the term's key
        raise spec_error(source, '', str(exc)) from exc
    except ValueError as exc:
        raise spec_error(source, 'features', str(exc)) from exc

