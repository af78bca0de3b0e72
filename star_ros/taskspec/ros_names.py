"""ROS 2 topic names checked without rclpy (the task spec and the model code stay ROS-free).

A task spec names topics relative to the node's namespace (``hand_pose``,
``arm/joint_states``) so that namespaces and remapping work.  Such a name is valid when,
as rcl checks it once expanded (``rcl_validate_topic_name``, ``rmw_validate_full_topic_name``):

* it is not empty and at most :data:`MAX_LENGTH` characters (rmw allows 247 for the fully
  qualified name; the rest is left for a namespace);
* it holds only ASCII letters, digits, ``_`` and ``/`` (no spaces, dots, dashes, no
  non-ASCII letters, no ``{substitutions}`` or ``~``);
* it does not start with ``/`` (relative) and does not end with ``/``, and no ``//``;
* no token (the parts between ``/``) starts with a digit.

The test suite checks these rules against rclpy's own validators on a seeded corpus.
"""
from __future__ import annotations

import re

__all__ = ['MAX_LENGTH', 'relative_topic_problem']

MAX_LENGTH = 200
_ALLOWED = re.compile(r'[A-Za-z0-9_/]*')


def relative_topic_problem(name) -> str | None:
    """Why ``name`` is not a valid relative ROS 2 topic name, or None if it is."""
    if not isinstance(name, str):
        return f'must be a topic name (a string), not {type(name).__name__} {_short(name)}'
    if not name:
        return 'must be a topic name, not empty'
    if name.startswith(('/', '~')):
        return (f'topic names are relative (write {name.lstrip("/~")!r}, not {name!r}) so '
                f'that remapping and namespaces work')
    if len(name) > MAX_LENGTH:
        return f'topic name of {len(name)} characters (at most {MAX_LENGTH})'
    if not _ALLOWED.fullmatch(name):
        bad = next(c for c in name if not _ALLOWED.fullmatch(c))
        return (f'{_short(name)} is not a ROS topic name: {bad!r} is not allowed (only ASCII '
                f'letters, digits, _ and /)')
    if name.endswith('/') or '//' in name:
        return f'{name!r} is not a ROS topic name: empty part between slashes'
    if any(tok[:1].isdigit() for tok in name.split('/')):
        return f'{name!r} is not a ROS topic name: a part starts with a digit'
    return None


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + '...'
