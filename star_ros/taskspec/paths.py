"""Any numeric field of any installed message type, named by its ``ros2 topic echo --field``
path (``wrench.force.x``, ``position[3]``, ``pose.pose.position.x``, ``data[0]``), checked
against the type's definition when the spec is loaded.  No rclpy.

Definitions come from the typestore of :mod:`star_ros.bags.types` (the ROS 2 Jazzy types of
``rosbags`` plus every installed ``.msg`` file, registered on first use), the same the
recorder records with, so a type the recorder can record, a spec can read.
"""
from __future__ import annotations

import functools
import re

__all__ = ['FieldPathError', 'NUMERIC_TYPES', 'has_header', 'known_type', 'resolve_path']

NUMERIC_TYPES = frozenset({'float32', 'float64', 'int8', 'int16', 'int32', 'int64', 'uint8',
                           'uint16', 'uint32', 'uint64', 'byte', 'octet', 'char', 'bool'})
_SEGMENT = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)(?:\[(\d+)\])?$')
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4      # rosbags' Nodetype values


class FieldPathError(ValueError):
    """A field path that the message type does not have (the message says why)."""


def _fields(msgtype: str) -> list:
    from ..bags.types import ensure_types, typestore
    store = typestore()
    if msgtype not in store.fielddefs:
        problems = ensure_types(msgtype)
        if msgtype not in store.fielddefs:
            raise FieldPathError(f'{msgtype} is not an installed message type'
                                 + (f' ({problems[0]})' if problems else ''))
    return store.fielddefs[msgtype][1]


def known_type(msgtype: str) -> bool:
    """True: ``msgtype`` is installed (its definition can be read)."""
    try:
        _fields(msgtype)
    except FieldPathError:
        return False
    return True


def has_header(msgtype: str) -> bool:
    """True: the type's first field is ``header`` (std_msgs/Header), stamped."""
    fields = _fields(msgtype)
    return bool(fields) and fields[0][0] == 'header' and fields[0][1][0] == _NAME and \
        fields[0][1][1] == 'std_msgs/msg/Header'


@functools.lru_cache(maxsize=512)
def resolve_path(msgtype: str, path: str) -> tuple:
    """The steps ``((attribute, index or None), ...)`` to a numeric value of ``msgtype``;
    FieldPathError naming the first segment that does not fit."""
    if not isinstance(path, str) or not path:
        raise FieldPathError(f'a field path is a string like wrench.force.x, not {path!r}')
    steps = []
    current, where = msgtype, msgtype
    parts = path.split('.')
    for i, part in enumerate(parts):
        m = _SEGMENT.match(part)
        if m is None:
            raise FieldPathError(f'{part!r} is not a field name (name or name[index])')
        name, index = m.group(1), m.group(2)
        fields = dict(_fields(current))
        if name not in fields:
            raise FieldPathError(f'{where} has no field {name!r} (fields: '
                                 f'{", ".join(fields) or "none"})')
        kind, desc = fields[name]
        if kind in (_ARRAY, _SEQUENCE):
            if index is None:
                raise FieldPathError(f'{where}.{name} is an array: name one element, e.g. '
                                     f'{name}[0]')
            (kind, desc), size = desc
            if kind == _ARRAY or (kind == _SEQUENCE):
                raise FieldPathError(f'{where}.{name}: arrays of arrays are not read')
            if _ARRAY == fields[name][0] and int(index) >= size:
                raise FieldPathError(f'{where}.{name} has {size} elements, not {int(index) + 1}')
        elif index is not None:
            raise FieldPathError(f'{where}.{name} is not an array: drop [{index}]')
        steps.append((name, None if index is None else int(index)))
        last = i == len(parts) - 1
        if kind == _NAME:
            if last:
                raise FieldPathError(f'{where}.{name} is a {desc}, not a number: name one of its '
                                     f'fields ({", ".join(dict(_fields(desc)))})')
            current, where = desc, f'{where}.{name}'
        elif kind == _BASE:
            base = desc[0]
            if base not in NUMERIC_TYPES:
                raise FieldPathError(f'{where}.{name} is a {base}, not a number')
            if not last:
                raise FieldPathError(f'{where}.{name} is a {base}: it has no field '
                                     f'{parts[i + 1]!r}')
    return tuple(steps)
