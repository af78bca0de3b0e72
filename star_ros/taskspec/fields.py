"""The message types a task spec reads and their fields (``MESSAGE_FIELDS``).  No rclpy.

A field is named as written in a spec: short (relative to the message's pose / wrench /
twist / point / vector, e.g. ``force.z``) or, for scalars, by its full path as
``ros2 topic echo --field`` writes it (``wrench.force.z``).
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    'FieldDef', 'field_def', 'field_list', 'MESSAGE_FIELDS', 'UNSTAMPED_TYPES', 'CHANNEL_TYPES',
    'JOINT_STATE', 'POSE_STAMPED', 'WRENCH_STAMPED', 'TWIST_STAMPED', 'ODOMETRY',
    'POINT_STAMPED', 'VECTOR3_STAMPED', 'FLOAT64_MULTI_ARRAY', 'FLOAT64',
    'POSE_FIELDS', 'JOINT_FIELDS', 'ANGLE_FIELDS',
]

JOINT_STATE = 'sensor_msgs/msg/JointState'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
WRENCH_STAMPED = 'geometry_msgs/msg/WrenchStamped'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
POINT_STAMPED = 'geometry_msgs/msg/PointStamped'
VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
ODOMETRY = 'nav_msgs/msg/Odometry'
FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
FLOAT64 = 'std_msgs/msg/Float64'
# Types without a header: usable only with `stamp: arrival` (receive time / bag log time).
UNSTAMPED_TYPES = (FLOAT64_MULTI_ARRAY, FLOAT64)
ANGLE_FIELDS = ('roll', 'pitch', 'yaw')
JOINT_FIELDS = ('position', 'velocity', 'effort')


@dataclass(frozen=True)
class FieldDef:
    """Where a channel's value is in a message: an attribute path (``pose.position.x``), or
    an angle (``angle`` = roll|pitch|yaw) of the quaternion at ``path``; ``kind`` 'joint'
    (JointState column ``path``) or 'index' (element ``index`` of the sequence at ``path``)."""

    path: str
    angle: str | None = None
    kind: str = 'scalar'          # 'scalar' | 'angle' | 'joint' | 'index'


def _xyz(prefix: str, short: str, parts: str = 'xyz') -> dict:
    return {f'{short}.{c}': FieldDef(f'{prefix}{short}.{c}') for c in parts}


def _pose(prefix: str) -> dict:
    out = {**_xyz(prefix, 'position'), **_xyz(prefix, 'orientation', 'xyzw')}
    out.update({a: FieldDef(f'{prefix}orientation', a, 'angle') for a in ANGLE_FIELDS})
    return out


def _with_full_paths(fields: dict) -> dict:
    """Every scalar field also under its full path, as `ros2 topic echo --field` writes it."""
    out = dict(fields)
    for f in fields.values():
        if f.kind == 'scalar':
            out.setdefault(f.path, f)
    return out


# message type -> {field name as written in a spec: FieldDef}; the short names (relative to
# the message's pose / wrench / twist / point / vector) and, for scalars, the full paths
_SHORT_FIELDS: dict[str, dict[str, FieldDef]] = {
    JOINT_STATE: {f: FieldDef(f, kind='joint') for f in JOINT_FIELDS},
    POSE_STAMPED: _pose('pose.'),
    WRENCH_STAMPED: {**_xyz('wrench.', 'force'), **_xyz('wrench.', 'torque')},
    TWIST_STAMPED: {**_xyz('twist.', 'linear'), **_xyz('twist.', 'angular')},
    ODOMETRY: {**_pose('pose.pose.'), **_xyz('twist.twist.', 'linear'),
               **_xyz('twist.twist.', 'angular')},
    POINT_STAMPED: {c: FieldDef(f'point.{c}') for c in 'xyz'},
    VECTOR3_STAMPED: {c: FieldDef(f'vector.{c}') for c in 'xyz'},
    FLOAT64_MULTI_ARRAY: {'data': FieldDef('data', kind='index')},
    FLOAT64: {'data': FieldDef('data')},
}
MESSAGE_FIELDS = {t: _with_full_paths(d) for t, d in _SHORT_FIELDS.items()}
POSE_FIELDS = tuple(_SHORT_FIELDS[POSE_STAMPED])
CHANNEL_TYPES = tuple(MESSAGE_FIELDS)


def field_def(msgtype: str, fld: str) -> FieldDef:
    return MESSAGE_FIELDS[msgtype][fld]


def field_list(msgtype: str) -> str:
    """The short names of a type's fields (error messages)."""
    return ', '.join(_SHORT_FIELDS[msgtype])
