"""Message fields -> channel values, for every message type a task spec reads.  No rclpy.

Duck-typed: rclpy messages, rosbags dataclasses and plain namespaces have the same attribute
names, so one reader serves bags and live topics.  Serialized messages (``bytes``, from a raw
subscription) are read in place where the type allows (:mod:`.cdr`: JointState) and otherwise
deserialized first (the ``deserialize`` function given to the reader); either way the values
are those the message object gives.  A reader raises :class:`Skip` with a
reason (``bad_message``, ``wrong_size``, ``missing_joint``, ``non_finite``, ``bad_quaternion``)
instead of returning a bad value.
"""
from __future__ import annotations

import array
import math
import struct
from operator import attrgetter
from typing import Any

import numpy as np

from ..taskspec import JOINT_STATE, field_def
from .cdr import CDR_LE, CdrLayoutError, JointStateCdr, raw_frame_id, raw_stamp

__all__ = ['Skip', 'TopicReader', 'frame_of', 'stamp_of']


class Skip(Exception):
    def __init__(self, reason: str, detail: str = ''):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


def stamp_of(msg: Any) -> int | None:
    """Header stamp in ns, or None for a message without a header; ``msg`` may be the CDR
    bytes of a stamped message (little-endian CDR)."""
    if msg.__class__ is bytes:
        return raw_stamp(msg)
    header = getattr(msg, 'header', None)
    if header is None:
        return None
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def frame_of(msg: Any) -> str | None:
    """``header.frame_id``, or None for a message without a header (or unreadable bytes)."""
    if msg.__class__ is bytes:
        try:
            return raw_frame_id(msg)
        except CdrLayoutError:
            return None
    header = getattr(msg, 'header', None)
    frame = getattr(header, 'frame_id', None)
    return frame if isinstance(frame, str) else None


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


_F64 = struct.Struct('<d').unpack_from
_ANGLES = {'roll': _roll, 'pitch': _pitch, 'yaw': _yaw}


def _path_getter(f):
    """msg -> float along a field path of any type (``wrench.force.x``, ``position[3]``);
    an element beyond a sequence's end is Skip('wrong_size')."""
    if all(i is None for _, i in f.steps):
        get = attrgetter(f.path)
        return lambda msg: float(get(msg))
    steps = f.steps

    def value(msg):
        x = msg
        for name, i in steps:
            x = getattr(x, name)
            if i is not None:
                if len(x) <= i:
                    raise Skip('wrong_size', f'{name} has {len(x)} values, [{i}] is used')
                x = x[i]
        return float(x)
    return value


def _getter(msgtype: str, channel):
    """A function msg -> float for one channel of a non-JointState topic."""
    f = field_def(msgtype, channel.field)
    if f.kind == 'path':
        return _path_getter(f)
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

    def __init__(self, topic: str, msgtype: str, channels, projections, deserialize=None):
        self.topic = topic
        self.msgtype = msgtype
        self.channels = channels            # list of Channel
        self.n = len(channels)
        self.fields = sorted({c.field for c in channels})
        self.projections = projections
        self._plans: dict[tuple, Any] = {}
        self._last_names: list | None = None    # the names of the last good plan, and it:
        self._last_plan = None                  # a live topic sends the same names each time
        self._last_raw_names: list | None = None    # the same for serialized messages
        self._last_raw_plan = None
        self.missing_joints: set[str] = set()
        if msgtype != JOINT_STATE:
            self._getters = [_getter(msgtype, c) for c in channels]
        # serialized messages: read in place (JointState), else deserialize(bytes) -> message
        self.cdr = JointStateCdr() if msgtype == JOINT_STATE else None
        self.deserialize = deserialize

    @property
    def reads_raw(self) -> bool:
        """True: serialized messages of this topic are read without deserializing them."""
        return self.cdr is not None

    def reads_in_place(self, raw: bytes) -> bool:
        """True: this serialized message is kept and read as bytes (its header stamp at
        offset 4); False: it is to be deserialized first (:meth:`deserialized`)."""
        return self.cdr is not None and len(raw) >= 16 and raw.startswith(CDR_LE)

    def deserialized(self, raw: bytes):
        """The message of the bytes (the ``deserialize`` function); Skip('bad_message')."""
        if self.deserialize is None:
            raise Skip('bad_message', 'a serialized message that this reader cannot decode '
                                      'and no deserializer')
        try:
            return self.deserialize(raw)
        except Exception as exc:
            raise Skip('bad_message', f'cannot deserialize ({type(exc).__name__}: {exc})') \
                from None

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
        if msg.__class__ is bytes:
            try:
                out = self._joint_values_raw(msg)
            except CdrLayoutError:      # a layout not read in place: the full deserialization
                return self.values(self.deserialized(msg))
            if not math.isfinite(sum(out)) and not all(map(math.isfinite, out)):
                raise self._non_finite(out)
            return out
        try:
            if self.msgtype == JOINT_STATE:
                out = self._joint_values(msg)
            else:
                out = [g(msg) for g in self._getters]
        except (AttributeError, TypeError, ValueError, IndexError) as exc:
            raise Skip('bad_message', str(exc)) from None
        if not math.isfinite(sum(out)):          # NaN/inf propagate into the sum
            if not all(map(math.isfinite, out)):
                raise self._non_finite(out)
        return out

    def _non_finite(self, out) -> Skip:
        """Skip('non_finite') naming the channels (state/action names) and their fields."""
        bad = [f'{c.name} ({c.field}{f" {c.joint}" if c.joint else ""}) = {v}'
               for c, v in zip(self.channels, out) if not math.isfinite(v)]
        return Skip('non_finite', ', '.join(bad))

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

    def _joint_values_raw(self, raw: bytes) -> list:
        """``_joint_values`` of the serialized message: the same checks, in the same order,
        and the same doubles."""
        if self.cdr is None:
            raise CdrLayoutError(f'{self.msgtype} is not read in place')
        names, cols = self.cdr.columns(raw)
        for f in self.fields:
            if cols[f][0] != len(names):
                raise Skip('wrong_size', f'{f}: {cols[f][0]} values for {len(names)} names')
        if names is self._last_raw_names:
            plan = self._last_raw_plan
        else:
            plan = self._plan(tuple(names))
            self._last_raw_names, self._last_raw_plan = names, plan
        out = []
        for f, i, w in plan:
            count, offset = cols[f]
            if w is None:
                out.append(_F64(raw, offset + 8 * i)[0])
            else:
                col = np.frombuffer(raw, dtype='<f8', count=count, offset=offset)
                out.append(float(col[i] @ w))
        return out
