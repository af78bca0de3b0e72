"""Message classes by type name and the QoS of the nodes' inputs (sensor data) and outputs."""
from __future__ import annotations

import importlib

from .errors import StartupError, one_line

__all__ = ['import_msg', 'input_qos', 'output_qos']


def import_msg(msgtype: str):
    """The rclpy class of ``pkg/msg/Type``; StartupError naming what is missing."""
    try:
        pkg, kind, name = msgtype.split('/')
    except ValueError:
        raise StartupError(f'message type {msgtype!r} is not of the form package/msg/Type') \
            from None
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
    except ImportError as exc:
        raise StartupError(f'message package {pkg} is not installed (needed for {msgtype}; '
                           f'{one_line(exc)})') from None
    try:
        cls = getattr(module, name)
    except AttributeError:
        raise StartupError(f'message type {msgtype}: package {pkg} has no {kind} {name}') \
            from None
    try:    # the C type support is loaded on first use: fail here, in one line, not there
        cls.__class__.__import_type_support__()
    except Exception as exc:
        raise StartupError(f'message package {pkg} is not installed completely: its type '
                           f'support does not load ({type(exc).__name__}: {one_line(exc)})') \
            from None
    return cls


def input_qos(depth: int, reliability: str = 'best_effort'):
    """Subscription QoS: keep last ``depth``, volatile, best effort (sensor data) or
    ``reliability='reliable'``."""
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(depth)),
                      reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=DurabilityPolicy.VOLATILE)


def output_qos(depth: int):
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(depth)),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
