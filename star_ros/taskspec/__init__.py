"""Task specs (``config/<task>.yaml``): which message fields become the model's state and action.

``load_task_spec(path_or_dict)`` returns a validated, frozen :class:`TaskSpec`; errors are
:class:`TaskSpecError` naming the file and the key.  ``spec`` (the TaskSpec and its loading),
``checks`` (the sections ``topics``, ``step``, ``projections``, ``labels``, ``model``),
``channels`` (``state``, ``action``, ``features``), ``fields`` (the message types and their
fields).  No rclpy here.
"""
from .channels import Channel
from .checks import LabelSpec, TaskSpecError
from .fields import (ANGLE_FIELDS, FLOAT64, FLOAT64_MULTI_ARRAY, JOINT_FIELDS, JOINT_STATE,
                     MESSAGE_FIELDS, ODOMETRY, POINT_STAMPED, POSE_FIELDS, POSE_STAMPED,
                     TWIST_STAMPED, UNSTAMPED_TYPES, VECTOR3_STAMPED, WRENCH_STAMPED, FieldDef,
                     field_def)
from .spec import TaskSpec, load_task_spec, resolve_spec_path

__all__ = [
    'Channel', 'FieldDef', 'LabelSpec', 'TaskSpec', 'TaskSpecError', 'load_task_spec',
    'resolve_spec_path', 'field_def', 'MESSAGE_FIELDS', 'UNSTAMPED_TYPES',
    'JOINT_STATE', 'POSE_STAMPED', 'WRENCH_STAMPED', 'TWIST_STAMPED', 'ODOMETRY',
    'POINT_STAMPED', 'VECTOR3_STAMPED', 'FLOAT64_MULTI_ARRAY', 'FLOAT64',
    'POSE_FIELDS', 'JOINT_FIELDS', 'ANGLE_FIELDS',
]
