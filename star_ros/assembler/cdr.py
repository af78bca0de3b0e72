"""Serialized messages read in place: the header stamp and the JointState columns a task spec
uses, straight from the CDR bytes of a raw subscription.  No rclpy.

At 1 kHz rclpy's deserialization of a JointState (header, seven joint names, three arrays:
Python objects and their type-checking setters) costs ~30 us once the caches have gone cold
between messages -- more than the assembler's own work.  A raw subscription hands the bytes
over instead; :class:`JointStateCdr` finds the columns in them (the names' bytes are compared
with those of the previous message, so the names are decoded only when they change) and the
reader unpacks the few doubles it needs.  Only plain little-endian CDR (XCDR1, what every
ROS 2 RMW sends by default) with a layout that checks out is read this way; anything else
raises :class:`CdrLayoutError` and the caller deserializes the message fully and reads the
object instead, so the values are those of the full deserialization in every case
(``test/assembler/test_cdr_in_place.py`` compares them for many messages).
"""
from __future__ import annotations

import struct

__all__ = ['CDR_LE', 'CdrLayoutError', 'JointStateCdr', 'STAMP', 'raw_stamp']

CDR_LE = b'\x00\x01'            # encapsulation kind of plain little-endian CDR
_U32 = struct.Struct('<I').unpack_from
STAMP = struct.Struct('<iI').unpack_from       # header.stamp (sec, nanosec) at offset 4
_HEADER_END = 16                # 4 encapsulation + 8 stamp + 4 frame_id length


class CdrLayoutError(Exception):
    """The bytes are not plain little-endian CDR of the expected layout."""


def raw_stamp(raw: bytes) -> int:
    """Header stamp (ns) of a serialized message that starts with a std_msgs/Header."""
    if len(raw) < _HEADER_END or not raw.startswith(CDR_LE):
        raise CdrLayoutError('not little-endian CDR')
    sec, nanosec = STAMP(raw, 4)
    return sec * 1_000_000_000 + nanosec


def _align(pos: int, size: int) -> int:
    """``pos`` aligned to ``size``; CDR aligns relative to the payload, which starts after
    the 4-byte encapsulation header."""
    return pos + (-(pos - 4) % size)


def _skip_string(raw: bytes, pos: int) -> int:
    """The position after the string at ``pos`` (aligned)."""
    n = _U32(raw, pos)[0]
    end = pos + 4 + n
    if end > len(raw) or (n and raw[end - 1] != 0):
        raise CdrLayoutError('string')
    return end


class JointStateCdr:
    """Columns of serialized sensor_msgs/JointState messages of one topic."""

    FIELDS = ('position', 'velocity', 'effort')

    def __init__(self):
        self._names_blob = b''      # the names' bytes of the last message, and its names
        self._names: list | None = None

    def columns(self, raw: bytes) -> tuple[list, dict]:
        """(joint names, {field: (count, byte offset of the first value)}).  The names are
        the same list object as long as the messages' names do not change."""
        if not raw.startswith(CDR_LE):
            raise CdrLayoutError('not little-endian CDR')
        size = len(raw)
        try:
            n = _U32(raw, 12)[0]                             # header: stamp, frame_id
            pos = _HEADER_END + n
            if pos > size or (n and raw[pos - 1] != 0):
                raise CdrLayoutError('frame_id')
            pos += -pos % 4
            blob = self._names_blob
            if self._names is not None and raw.startswith(blob, pos):
                names = self._names
                pos += len(blob)
            else:
                start = pos
                count = _U32(raw, pos)[0]
                pos += 4
                if 4 * count > size - pos:
                    raise CdrLayoutError('name count')
                names = []
                for _ in range(count):
                    pos = _align(pos, 4)
                    end = _skip_string(raw, pos)
                    n = end - pos - 4
                    names.append(raw[pos + 4:end - 1].decode() if n else '')
                    pos = end
                self._names_blob, self._names = raw[start:pos], names
            cols = {}
            for f in self.FIELDS:          # _align inlined: this runs at every message
                pos += -pos % 4             # (pos - 4) % 4 == pos % 4
                count = _U32(raw, pos)[0]
                pos += 4
                if count:       # no alignment before an empty sequence's (absent) first element
                    pos += (4 - pos) % 8    # aligned to 8 relative to the payload at 4
                cols[f] = (count, pos)
                pos += 8 * count
        except (struct.error, UnicodeDecodeError) as exc:
            raise CdrLayoutError(str(exc)) from None
        if pos > size:
            raise CdrLayoutError('truncated')
        return names, cols
