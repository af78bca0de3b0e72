"""Message fields -> channel values, for every message type a task spec reads.  No rclpy.

Duck-typed: rclpy messages, rosbags dataclasses and plain namespaces have the same attribute
names, so one reader serves bags and live topics.  A reader raises :class:`Skip` with a
reason (``bad_message``, ``wrong_size``, ``missing_joint``, ``non_finite``, ``bad_quaternion``)
instead of returning a bad value.
"""
from __future__ import annotations

import array
import math
from operator import attrgetter
from typing import Any

import numpy as np

from ..taskspec import JOINT_STATE, field_def

__all__ = ['Skip', 'TopicReader', 'stamp_of']


class Skip(Exception):
    def __init__(self, reason: str, detail: str = ''):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


def stamp_of(msg: Any) -> int | None:
    """Header stamp in ns, or None for a message without a header."""
    header = getattr(msg, 'header', None)
    if header is None:
        return None
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _unit_quat(q):
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n):
        raise Skip('non_finite')
    if n < 1e-9:
        raise Skip('bad_quaternion')
    return x / n, y / n, z / n, w / n


def _roll(q):
    x, y, z, w = _unit_quat(q)
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


def _pitch(q):
    x, y, z, w = _unit_quat(q)
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))


def _yaw(q):
    x, y, z, w = _unit_quat(q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


_ANGLES = {'roll': _roll, 'pitch': _pitch, 'yaw': _yaw}


def _getter(msgtype: str, channel):
    """A function msg -> float for one channel of a non-JointState topic."""
    f = field_def(msgtype, channel.field)
    get = attrgetter(f.path)
    if f.kind == 'angle':
        angle = _ANGLES[f.angle]
        return lambda msg: angle(get(msg))
    if f.kind == 'index':
        i = channel.index

        def element(msg):
            seq = get(msg)
            if len(seq) <= i:
                raise Skip('wrong_size', f'{f.path} has {len(seq)} values, index {i} is used')
            return float(seq[i])
        return element
    return lambda msg: float(get(msg))


class TopicReader:
    """Validates one topic's messages and extracts the values of its channels."""

    def __init__(self, topic: str, msgtype: str, channels, projections):
        self.topic = topic
        self.msgtype = msgtype
        self.channels = channels            # list of Channel
        self.n = len(channels)
        self.fields = sorted({c.field for c in channels})
        self.projections = projections
        self._plans: dict[tuple, Any] = {}
        self._last_names: list | None = None    # the names of the last good plan, and it:
        self._last_plan = None                  # a live topic sends the same names each time
        self.missing_joints: set[str] = set()
        if msgtype != JOINT_STATE:
            self._getters = [_getter(msgtype, c) for c in channels]

    def _plan(self, names: tuple):
        plan = self._plans.get(names)
        if plan is None:
            index = {n: i for i, n in enumerate(names)}
            if len(index) != len(names):
                plan = Skip('wrong_size', 'repeated joint names')
            else:
                plan = []
                for c in self.channels:
                    if c.joint is not None:
                        i = index.get(c.joint)
                        if i is None:
                            self.missing_joints.add(c.joint)
                            plan = Skip('missing_joint', c.joint)
                            break
                        plan.append((c.field, i, None))
                    else:
                        weights = self.projections[c.projection]
                        missing = [j for j in weights if j not in index]
                        if missing:
                            self.missing_joints.update(missing)
                            plan = Skip('missing_joint', missing[0])
                            break
                        idx = np.array([index[j] for j in weights], dtype=np.intp)
                        w = np.array(list(weights.values()), dtype=float)
                        plan.append((c.field, idx, w))
            if len(self._plans) > 16:
                self._plans.clear()
            self._plans[names] = plan
        if isinstance(plan, Skip):
            raise plan
        return plan

    def values(self, msg) -> list:
        """The channel values of a message (floats, in channel order); raises Skip(reason)."""
        try:
            if self.msgtype == JOINT_STATE:
                out = self._joint_values(msg)
            else:
                out = [g(msg) for g in self._getters]
        except (AttributeError, TypeError, ValueError, IndexError) as exc:
            raise Skip('bad_message', str(exc)) from None
        if not math.isfinite(sum(out)):          # NaN/inf propagate into the sum
            if not all(map(math.isfinite, out)):
                raise Skip('non_finite')
        return out

    def _joint_values(self, msg) -> list:
        names = msg.name
        columns = {}
        for f in self.fields:
            col = getattr(msg, f)
            # rclpy: array.array('d') (indexed as it is); rosbags: ndarray; else a list
            if not (isinstance(col, array.array) and col.typecode == 'd'):
                col = np.asarray(col, dtype=float)
                if col.ndim != 1:
                    raise Skip('wrong_size', f'{f}: {col.size} values for {len(names)} names')
            if len(col) != len(names):
                raise Skip('wrong_size', f'{f}: {len(col)} values for {len(names)} names')
            columns[f] = col
        if type(names) is list and names == self._last_names:   # no tuple to build, hash
            plan = self._last_plan
        else:
            plan = self._plan(tuple(names))
            self._last_names, self._last_plan = list(names), plan
        out = []
        for f, i, w in plan:
            col = columns[f]
            if w is None:
                out.append(col[i])
            else:
                if not isinstance(col, np.ndarray):
                    col = np.frombuffer(col, dtype=np.float64)
                out.append(float(col[i] @ w))
        return out
