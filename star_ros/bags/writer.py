"""Writing rosbag2 bags durably (pure Python, no rclpy): the recorder's and the simulator's.

Writing goes through ``rosbags``' writer with a durable layer (:class:`BagWriter`): sqlite3
transactions are committed, and MCAP chunks written out, at least every ``flush_period``
seconds, so a writer killed with SIGKILL loses at most that window; ``star_ros.bags.repair``
then rebuilds ``metadata.yaml`` (and an MCAP file's summary).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

from .errors import BagError
from .storage import STORAGE_FORMATS
from .types import ensure_types, typestore

__all__ = ['BagWriter', 'DEFAULT_FLUSH_PERIOD']

DEFAULT_FLUSH_PERIOD = 0.1      # s: the most a SIGKILL loses of what the writer was given


class BagWriter:
    """Write a rosbag2 bag (sqlite3 or mcap) message by message, durably.

    ``with BagWriter(path) as bag: bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')``
    then ``bag.write(topic, stamp_ns, msg)`` for a rosbags message, or ``bag.write_raw`` for
    CDR bytes received from DDS.  What was written is on disk (in the OS, not fsync'ed) at most
    ``flush_period`` seconds later: sqlite3 in WAL mode commits a transaction, MCAP closes its
    chunk (each chunk ≤ 1 MiB, as rosbags writes them) and flushes the file.  A long-running
    writer calls :meth:`tick` from its loop so a pause in the input does not hold a batch back.
    ``close()`` writes ``metadata.yaml`` (and the MCAP summary); a writer killed before that
    leaves a bag ``star_ros.bags.repair`` completes.
    """

    def __init__(self, path: str | Path, storage: str = 'sqlite3',
                 flush_period: float = DEFAULT_FLUSH_PERIOD) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGE_FORMATS:
            raise BagError(f'{path}: storage must be one of {STORAGE_FORMATS}, not {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: exists already; a bag is never overwritten')
        plugin = StoragePlugin.SQLITE3 if storage == 'sqlite3' else StoragePlugin.MCAP
        self.storage = storage
        self.flush_period = float(flush_period)
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        try:
            self._writer.open()
        except Exception as exc:
            raise BagError(f'{self.path}: cannot create the bag ({exc})') from exc
        if storage == 'sqlite3':
            # WAL: a commit appends to the log without rewriting pages, and survives a kill;
            # NORMAL: no fsync per commit (a process kill loses nothing the OS holds)
            conn = self._writer.storage.conn
            conn.execute('PRAGMA journal_mode=WAL')
            conn.execute('PRAGMA synchronous=NORMAL')
        self._connections: dict[str, Any] = {}
        self._msgtypes: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._unflushed = 0
        self._oldest_unflushed = 0.0
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles: Sequence[Any] = ()):
        """Declare a topic (rosbags Qos list: see :func:`qos_from_rclpy`); writing to an
        undeclared topic is an error."""
        if topic in self._connections:
            if self._msgtypes[topic] != msgtype:
                raise BagError(f'{self.path}: topic {topic} already has type '
                               f'{self._msgtypes[topic]}, not {msgtype}')
            return
        problems = ensure_types(msgtype)
        if msgtype not in typestore().fielddefs:
            raise BagError(f'{self.path}: unknown message type {msgtype} for topic {topic} '
                           f'({"; ".join(problems) or "no .msg definition installed"})')
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(),
            offered_qos_profiles=list(offered_qos_profiles))
        self._msgtypes[topic] = msgtype
        self.counts[topic] = 0
        if self.storage == 'sqlite3':
            self._writer.storage.conn.commit()      # a killed bag still knows its topics

    def write_raw(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Write already serialized CDR bytes (as delivered by a raw rclpy subscription)."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f'{self.path}: topic {topic} was not added') from None
        self._writer.write(connection, int(log_time_ns), bytes(data))
        self.counts[topic] += 1
        now = time.monotonic()
        if not self._unflushed:
            self._oldest_unflushed = now
        self._unflushed += 1
        if now - self._oldest_unflushed >= self.flush_period:
            self.flush()

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialize a rosbags message of the topic's type and write it."""
        data = typestore().serialize_cdr(msg, self._msgtypes[topic])
        self.write_raw(topic, log_time_ns, data)

    def tick(self, now: float | None = None) -> None:
        """Flush if the oldest unflushed message is ``flush_period`` old (``time.monotonic``)."""
        if self._unflushed and ((time.monotonic() if now is None else now)
                                - self._oldest_unflushed >= self.flush_period):
            self.flush()

    def flush(self) -> None:
        """Put everything written so far into the storage file (sqlite3 commit / MCAP chunk)."""
        if self._closed or not self._unflushed:
            return
        storage = self._writer.storage
        if self.storage == 'sqlite3':
            storage.conn.commit()
        else:
            if storage.chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        self._unflushed = 0

    def close(self) -> None:
        if self._closed:
            return
        self.flush()
        self._closed = True
        if self.storage == 'sqlite3':
            conn = self._writer.storage.conn
            conn.commit()
            conn.execute('PRAGMA journal_mode=DELETE')   # one self-contained .db3 file again
        self._writer.close()

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

