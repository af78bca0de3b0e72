"""Message types for bags: the Jazzy types of ``rosbags`` plus the installed ``.msg`` definitions.

One process-wide typestore (:func:`typestore`) serves the recorder, the simulator's dataset
writer and the trainer.  Installed definitions are found through the ament index
(``share/ament_index/resource_index/packages`` under each ``AMENT_PREFIX_PATH`` entry and this
interpreter's prefix, i.e. the venv: ``share/<pkg>/msg/*.msg``); this project's own
``star_ros_interfaces`` is registered when the store is made, any other type on first use
(:func:`ensure_types`), with the types it refers to.
"""
from __future__ import annotations

import functools
import logging
import os
import sys
from pathlib import Path
from typing import Any, Iterable

__all__ = ['OWN_PACKAGES', 'ensure_types', 'installed_hash', 'installed_msg_files',
           'qos_from_rclpy', 'register_msg_files', 'store_from_definition', 'typestore']

log = logging.getLogger('star_ros.bags')


def installed_msg_files() -> dict[str, Path]:
    """``{'pkg/msg/Name': path}`` of the ``.msg`` files of every package in the ament index
    (``share/ament_index/resource_index/packages`` under each ``AMENT_PREFIX_PATH`` entry
    and this interpreter's prefix, i.e. the venv)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    found: dict[str, Path] = {}
    for prefix in dict.fromkeys(prefixes):
        index = Path(prefix, 'share', 'ament_index', 'resource_index', 'packages')
        if not index.is_dir():
            continue
        for pkg in sorted(os.listdir(index)):
            for f in sorted(Path(prefix, 'share', pkg, 'msg').glob('*.msg')):
                found.setdefault(f'{pkg}/msg/{f.stem}', f)
    return found


def _referenced_types(fielddefs) -> set[str]:
    """Message type names a parsed definition refers to (nested, array and sequence fields)."""
    out: set[str] = set()

    def walk(obj):
        if isinstance(obj, str):
            if obj.count('/') == 2:
                out.add(obj)
        elif isinstance(obj, (tuple, list)):
            for x in obj:
                walk(x)
    for _, fields in fielddefs.values():
        for _, desc in fields:
            walk(desc)
    return out


def register_msg_files(files: dict[str, Path], store=None, names: Iterable[str] | None = None
                       ) -> list[str]:
    """Register types from ``{'pkg/msg/Name': .msg path}`` that the store does not have yet
    (all of them, or ``names`` and the types they refer to); returns one line per type that
    could not be registered (its definition does not parse or refers to an unknown type)."""
    from rosbags.typesys import get_types_from_msg
    store = typestore() if store is None else store
    todo = list(files if names is None else names)
    parsed: dict[str, tuple] = {}
    problems = []
    while todo:
        name = todo.pop()
        if name in store.fielddefs or name in parsed:
            continue
        path = files.get(name)
        if path is None:
            problems.append(f'{name}: no .msg definition installed')
            continue
        try:
            types = get_types_from_msg(Path(path).read_text(), name)
        except Exception as exc:  # a malformed .msg: skip the type, say why
            problems.append(f'{name} ({path}): {" ".join(str(exc).split())}')
            continue
        parsed.update(types)
        todo.extend(_referenced_types(types))
    # rosbags registers dangling references without complaint: keep out every type that
    # refers (through any chain) to a type neither in the store nor parsed here
    refs = {name: _referenced_types({name: d}) for name, d in parsed.items()}
    bad: dict[str, str] = {}
    changed = True
    while changed:
        changed = False
        for name, wanted in refs.items():
            if name in bad:
                continue
            lacking = next((r for r in sorted(wanted) if r in bad or (
                r not in parsed and r not in store.fielddefs)), None)
            if lacking is not None:
                bad[name] = lacking
                changed = True
    problems += [f'{name}: refers to {r}, which is not available' for name, r in bad.items()]
    good = {name: d for name, d in parsed.items() if name not in bad}
    if good:
        store.register(good)
    return problems


OWN_PACKAGES = ('star_ros_interfaces',)   # registered when the typestore is made


@functools.lru_cache(maxsize=1)
def _installed() -> dict[str, Path]:
    return installed_msg_files()


@functools.lru_cache(maxsize=1)
def typestore():
    """The process-wide typestore: ROS 2 Jazzy types, this project's own interface types, and
    any other installed type once :func:`ensure_types` asked for it (a full ROS install has
    ~1000 definitions, ~2 ms each to parse: only those used are)."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    own = [n for n in _installed() if n.split('/')[0] in OWN_PACKAGES]
    for line in register_msg_files(_installed(), store, own):
        log.warning('message type not registered: %s', line)
    return store


def ensure_types(*msgtypes: str) -> list[str]:
    """Register installed types (and what they refer to) that the typestore lacks; returns
    the problems, one line per type that is not installed or does not parse."""
    missing = [m for m in msgtypes if m not in typestore().fielddefs]
    if not missing:
        return []
    return register_msg_files(_installed(), typestore(), missing)


@functools.lru_cache(maxsize=None)
def installed_hash(msgtype: str) -> str:
    return typestore().hash_rihs01(msgtype)


@functools.lru_cache(maxsize=64)
def store_from_definition(msgtype: str, encoding: str, text: str):
    """A typestore of the definition a bag carries (types of another version or unknown here)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
    store = get_typestore(Stores.EMPTY)
    if encoding == 'ros2msg':
        types = get_types_from_msg(text, msgtype)
    else:
        sep = '=' * 80 + '\n'
        types = {}
        for part in (text.split(sep)[1:] if text.startswith(sep + 'IDL: ') else [text]):
            types.update(get_types_from_idl(part.split('\n', 1)[1] if part.startswith('IDL: ')
                                            else part))
    store.register(types)
    return store


def qos_from_rclpy(profile) -> Any:
    """A ``rosbags`` Qos (what ``metadata.yaml`` stores as offered_qos_profiles) of an rclpy
    QoSProfile, e.g. ``TopicEndpointInfo.qos_profile`` of a publisher."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def dur(d):
        return QosTime(*divmod(int(d.nanoseconds), 1_000_000_000))
    return Qos(QosHistory(int(profile.history)), int(profile.depth),
               QosReliability(int(profile.reliability)), QosDurability(int(profile.durability)),
               dur(profile.deadline), dur(profile.lifespan), QosLiveliness(int(profile.liveliness)),
               dur(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))
