"""rosbag2 reading and writing through ``rosbags`` (pure Python, no rclpy).

One writer serves the recorder (raw CDR bytes received from DDS) and the simulator's
headless dataset writer (messages built from the ``rosbags`` typestore).  One reader
serves the trainer and the tests.  Both speak the Jazzy message definitions so that the
bags are the ones ``ros2 bag`` writes: ``metadata.yaml`` plus sqlite3 or mcap storage,
CDR little-endian payloads and the type hashes of the Jazzy types.
"""
from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

__all__ = [
    'BagError', 'BagMessage', 'BagWriter', 'STORAGE_FORMATS', 'bag_topics', 'describe_topics',
    'read_messages', 'read_raw', 'typestore',
]

STORAGE_FORMATS = ('sqlite3', 'mcap')


class BagError(RuntimeError):
    """A bag could not be read or written; the message names the bag and the reason."""


@functools.lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore of ``rosbags`` (message classes, CDR codecs, hashes)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@dataclass(frozen=True)
class BagMessage:
    """One deserialized message of a bag."""

    topic: str
    msgtype: str          # e.g. 'sensor_msgs/msg/JointState'
    log_time_ns: int      # the time the message was recorded (bag timestamp)
    msg: Any              # a rosbags dataclass with the same field names as the rclpy type
    bag: str              # path of the bag it came from


class BagWriter:
    """Write a rosbag2 bag (sqlite3 or mcap) message by message.

    ``with BagWriter(path) as bag: bag.add_topic('joint_states', 'sensor_msgs/msg/JointState')``
    then ``bag.write(topic, stamp_ns, msg)`` for a rosbags message, or ``bag.write_raw`` for
    CDR bytes received from DDS.  ``close()`` (also on ``__exit__``) writes ``metadata.yaml``;
    everything written before is kept even if the caller dies afterwards only when close ran,
    so long-running writers must close in their signal handlers.
    """

    def __init__(self, path: str | Path, storage: str = 'sqlite3') -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGE_FORMATS:
            raise BagError(f'{path}: storage must be one of {STORAGE_FORMATS}, not {storage!r}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: exists already; a bag is never overwritten')
        plugin = StoragePlugin.SQLITE3 if storage == 'sqlite3' else StoragePlugin.MCAP
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._msgtypes: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles: Sequence[Any] = ()):
        """Declare a topic; writing to an undeclared topic is an error."""
        if topic in self._connections:
            if self._msgtypes[topic] != msgtype:
                raise BagError(f'{self.path}: topic {topic} already has type '
                               f'{self._msgtypes[topic]}, not {msgtype}')
            return
        if msgtype not in typestore().fielddefs:
            raise BagError(f'{self.path}: unknown message type {msgtype} for topic {topic}')
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(),
            offered_qos_profiles=list(offered_qos_profiles))
        self._msgtypes[topic] = msgtype
        self.counts[topic] = 0

    def write_raw(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Write already serialized CDR bytes (as delivered by a raw rclpy subscription)."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f'{self.path}: topic {topic} was not added') from None
        self._writer.write(connection, int(log_time_ns), bytes(data))
        self.counts[topic] += 1

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialize a rosbags message of the topic's type and write it."""
        data = typestore().serialize_cdr(msg, self._msgtypes[topic])
        self.write_raw(topic, log_time_ns, data)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _open_reader(paths: Sequence[Path]):
    from rosbags.highlevel import AnyReader
    try:
        reader = AnyReader(list(paths), default_typestore=typestore())
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated error types here
        raise BagError(f'{", ".join(map(str, paths))}: not a readable rosbag2 bag ({exc})') from exc
    return reader


def bag_topics(path: str | Path) -> dict[str, tuple[str, int]]:
    """``{topic: (msgtype, message count)}`` of one bag."""
    reader = _open_reader([Path(path)])
    try:
        return {topic: (info.msgtype, info.msgcount) for topic, info in reader.topics.items()}
    finally:
        reader.close()


def describe_topics(topics: dict[str, tuple[str, int]]) -> str:
    """A one-line listing of what a bag contains, for error messages."""
    if not topics:
        return 'no topics'
    return ', '.join(f'{t} [{mt}, {n} msgs]' for t, (mt, n) in sorted(topics.items()))


def read_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Deserialized messages of one bag (a directory, split or not) in log-time order.

    ``topics`` restricts the topics read; topic names are compared without their leading
    slash, so ``joint_states`` and ``/joint_states`` are the same topic.  A missing topic
    raises :class:`BagError` listing what the bag does contain.
    """
    with _opened(path) as (path, reader):
        connections = reader.connections
        if topics is not None:
            by_name = {t.lstrip('/'): t for t in reader.topics}
            missing = [t for t in topics if t.lstrip('/') not in by_name]
            if missing:
                available = {t: (i.msgtype, i.msgcount) for t, i in reader.topics.items()}
                raise BagError(f'{path}: missing topic(s) {", ".join(missing)}; '
                               f'the bag contains {describe_topics(available)}')
            wanted = {by_name[t.lstrip('/')] for t in topics}
            connections = [c for c in connections if c.topic in wanted]
        for connection, log_time, raw in _records(path, reader, connections):
            try:
                msg = reader.deserialize(raw, connection.msgtype)
            except Exception as exc:
                raise BagError(f'{path}: message on {connection.topic} at {log_time} ns '
                               f'does not decode as {connection.msgtype} ({exc})') from exc
            yield BagMessage(connection.topic.lstrip('/'), connection.msgtype,
                             int(log_time), msg, str(path))


def read_raw(path: str | Path, topics: Iterable[str] | None = None
             ) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, log_time_ns, cdr_bytes)`` of one bag in log-time order, undecoded.

    For replaying a bag onto DDS exactly as recorded (rclpy publishers accept CDR bytes).
    Topic names keep their leading slash; ``topics`` are compared without it.
    """
    with _opened(path) as (path, reader):
        wanted = None if topics is None else {t.lstrip('/') for t in topics}
        connections = [c for c in reader.connections
                       if wanted is None or c.topic.lstrip('/') in wanted]
        for connection, log_time, raw in _records(path, reader, connections):
            yield connection.topic, connection.msgtype, int(log_time), bytes(raw)


@contextlib.contextmanager
def _opened(path: str | Path):
    """``(Path, open reader)`` of an existing bag; the reader is closed on exit."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    reader = _open_reader([path])
    try:
        yield path, reader
    finally:
        reader.close()


def _records(path: Path, reader, connections) -> Iterator[tuple[Any, int, bytes]]:
    """``reader.messages`` with storage errors as :class:`BagError`."""
    try:
        yield from reader.messages(connections=connections)
    except Exception as exc:  # truncated sqlite/mcap files surface here
        raise BagError(f'{path}: bag is damaged or truncated ({exc})') from exc
