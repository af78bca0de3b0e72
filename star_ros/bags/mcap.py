"""MCAP storage files record by record, complete or not (the reader of ``star_ros.bags`` and its repair).

An MCAP file is a magic, a header record, data records (chunks of schema/channel/message
records), then a summary and a footer.  A recorder killed mid-write leaves no summary and no
footer, and possibly a half-written last record; a damaged file may have garbage anywhere.
:func:`scan_mcap` therefore reads:

* with a valid footer and summary: every chunk at the offset its chunk index gives, so a
  damaged chunk costs that chunk only (it is reported, the others are read);
* otherwise: records in file order from the header on, up to the first record that does not
  parse (a killed recorder's torn tail), which is reported.

Only uncompressed and zstd chunks occur in rosbag2 (rosbags and rosbag2 write them).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_CHUNK_INDEX, OP_DATA_END = 0x08, 0x0F
_KNOWN_OPS = range(0x01, 0x11)
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_MSG_HEAD = struct.Struct('<HIQQ')      # channel id, sequence, log time, publish time
FOOTER_LEN = 1 + 8 + 20                 # opcode, length, summary start/offset start/crc


class McapDamage(ValueError):
    """A record that does not parse (the message says where and why)."""


@dataclass
class Schema:
    id: int
    name: str          # message type, e.g. 'std_msgs/msg/Int32'
    encoding: str      # 'ros2msg' | 'ros2idl'
    data: str          # the definition text


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict


@dataclass
class McapContents:
    schemas: dict = field(default_factory=dict)     # id -> Schema
    channels: dict = field(default_factory=dict)    # id -> Channel
    messages: list = field(default_factory=list)    # (channel id, log time ns, bytes), file order
    complete: bool = False                          # footer and summary were valid
    problems: list = field(default_factory=list)    # what could not be read, one line each
    end_of_data: int = 0                            # offset after the last good data record


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise McapDamage(f'string of {n} bytes runs past its record')
    return bytes(buf[pos:pos + n]).decode(), pos + n


def _records(buf, start: int, end: int):
    """``(opcode, content memoryview, offset)`` of the records in ``buf[start:end]``; raises
    :class:`McapDamage` at the first one that does not parse."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise McapDamage(f'record header cut off at byte {pos}')
        op = buf[pos]
        (n,) = _U64.unpack_from(buf, pos + 1)
        if op not in _KNOWN_OPS:
            raise McapDamage(f'invalid record opcode 0x{op:02x} at byte {pos}')
        if pos + 9 + n > end:
            raise McapDamage(f'record 0x{op:02x} at byte {pos} is cut off '
                             f'({n} bytes announced, {end - pos - 9} present)')
        yield op, buf[pos + 9:pos + 9 + n], pos
        pos += 9 + n


def _schema(rec) -> Schema:
    (sid,) = _U16.unpack_from(rec, 0)
    name, pos = _string(rec, 2)
    enc, pos = _string(rec, pos)
    data, _ = _string(rec, pos)
    return Schema(sid, name, enc, data)


def _channel(rec) -> Channel:
    cid, sid = struct.unpack_from('<HH', rec, 0)
    topic, pos = _string(rec, 4)
    enc, pos = _string(rec, pos)
    (n,) = _U32.unpack_from(rec, pos)
    pos += 4
    end, meta = pos + n, {}
    while pos < end:
        key, pos = _string(rec, pos)
        meta[key], pos = _string(rec, pos)
    return Channel(cid, sid, topic, enc, meta)


def _take(op: int, rec, out: McapContents) -> None:
    """Add a schema, channel or message record to ``out``."""
    if op == OP_SCHEMA:
        s = _schema(rec)
        out.schemas[s.id] = s
    elif op == OP_CHANNEL:
        c = _channel(rec)
        out.channels[c.id] = c
    elif op == OP_MESSAGE:
        cid, _, log_time, _ = _MSG_HEAD.unpack_from(rec, 0)
        out.messages.append((cid, log_time, bytes(rec[_MSG_HEAD.size:])))


def _chunk_records(rec) -> memoryview:
    """The uncompressed record bytes of a chunk record."""
    _, _, size, crc = struct.unpack_from('<QQQI', rec, 0)
    compression, pos = _string(rec, 28)
    (n,) = _U64.unpack_from(rec, pos)
    pos += 8
    if pos + n > len(rec):
        raise McapDamage('chunk records run past the chunk')
    data = rec[pos:pos + n]
    if compression == 'zstd':
        try:
            from compression import zstd          # Python >= 3.14
        except ImportError:
            from backports import zstd            # a dependency of rosbags
        data = zstd.decompress(bytes(data))
    elif compression:
        raise McapDamage(f'unsupported chunk compression {compression!r}')
    if len(data) != size:
        raise McapDamage(f'chunk holds {len(data)} bytes, its header says {size}')
    if crc and zlib.crc32(data) != crc:       # rosbag2 writes CRCs; rosbags writes 0 (none)
        raise McapDamage('chunk CRC mismatch')
    return memoryview(data)


def _take_chunk(rec, out: McapContents) -> None:
    """A chunk's records into ``out``, all or none (a damaged chunk adds nothing)."""
    part = McapContents()
    recs = _chunk_records(rec)
    for op, inner, _ in _records(recs, 0, len(recs)):
        _take(op, inner, part)
    out.schemas.update(part.schemas)
    out.channels.update(part.channels)
    out.messages.extend(part.messages)


def _summary(buf) -> tuple[int, int] | None:
    """``(summary start, footer start)`` when the file ends in a valid footer, else None."""
    if len(buf) < len(MAGIC) * 2 + FOOTER_LEN or bytes(buf[-8:]) != MAGIC:
        return None
    footer = len(buf) - 8 - FOOTER_LEN
    if buf[footer] != OP_FOOTER or _U64.unpack_from(buf, footer + 1)[0] != 20:
        return None
    (start,) = _U64.unpack_from(buf, footer + 9)
    if not start or not 8 < start <= footer:
        return None
    return start, footer


def _scan_indexed(buf, summary_start: int, footer: int, out: McapContents) -> None:
    chunk_offsets = []
    for op, rec, _ in _records(buf, summary_start, footer):
        if op == OP_CHUNK_INDEX:
            offset, length = struct.unpack_from('<QQ', rec, 16)
            chunk_offsets.append((offset, length))
        elif op in (OP_SCHEMA, OP_CHANNEL):
            _take(op, rec, out)
    for offset, length in chunk_offsets:
        try:
            (op, rec, _), = _records(buf, offset, offset + length)
            if op != OP_CHUNK:
                raise McapDamage(f'no chunk record at byte {offset}')
            _take_chunk(rec, out)
        except (McapDamage, struct.error, ValueError, UnicodeDecodeError) as exc:
            out.problems.append(f'chunk at byte {offset} unreadable ({exc})')
    out.end_of_data = summary_start


def _scan_sequential(buf, out: McapContents) -> None:
    pos = 8
    try:
        for op, rec, pos in _records(buf, 8, len(buf)):
            if op == OP_CHUNK:
                _take_chunk(rec, out)
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                _take(op, rec, out)
            elif op in (OP_DATA_END, OP_FOOTER):
                out.end_of_data = pos
                return
            out.end_of_data = pos + 9 + len(rec)
    except (McapDamage, struct.error, ValueError, UnicodeDecodeError) as exc:
        out.problems.append(f'{exc}; nothing after byte {out.end_of_data} is readable')
        return
    out.problems.append(f'no summary or footer after byte {out.end_of_data} (file not closed)')


def scan_mcap(path: str | Path) -> McapContents:
    """Schemas, channels and messages of an MCAP file, as much of it as is readable."""
    path = Path(path)
    out = McapContents()
    data = path.read_bytes()       # bags read here are episodes; slices below are views
    if len(data) < len(MAGIC):
        raise McapDamage(f'{path}: {len(data)} bytes, not an MCAP file')
    buf = memoryview(data)
    if bytes(buf[:8]) != MAGIC:
        raise McapDamage(f'{path}: no MCAP magic at the start')
    head = next(_records(buf, 8, len(buf)), None)
    if head is None or head[0] != OP_HEADER:
        raise McapDamage(f'{path}: no MCAP header record')
    found = _summary(buf)
    if found is not None:
        try:
            _scan_indexed(buf, *found, out)
            out.complete = True
        except (McapDamage, struct.error, ValueError) as exc:
            out.problems.append(f'summary unreadable ({exc}); scanned in order')
            found = None
    if found is None:
        out.schemas.clear(), out.channels.clear(), out.messages.clear()
        _scan_sequential(buf, out)
    return out
