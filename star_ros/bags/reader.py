"""Reading rosbag2 bags (pure Python, no rclpy): the trainer's, the tests' and the benches'.

A :class:`BagReader` opens a bag once: ``metadata.yaml`` parsed with PyYAML's C loader, sqlite3
through the standard library, MCAP through ``star_ros.bags.mcap`` (which also reads files a kill
left unterminated); messages decode with one process-wide typestore (``star_ros.bags.types``:
the Jazzy types of ``rosbags``, ``star_ros_interfaces``, and any ``.msg`` installed under the
ament index once :func:`ensure_types` asked for it).  Per topic, the messages the storage holds
are checked against the count ``metadata.yaml`` lists: a bag that lost messages is refused with
the numbers, or read with ``allow_partial=True`` and a warning.
"""
from __future__ import annotations

import contextlib
import logging
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from .errors import BagError
from .storage import STORAGE_FORMATS, Connection, McapStorage, Sqlite3Storage, StorageDamage
from .types import ensure_types, installed_hash, store_from_definition, typestore

__all__ = ['BagMessage', 'BagReader', 'TopicInfo', 'bag_topics', 'describe_topics', 'open_bag',
           'read_messages', 'read_raw']

log = logging.getLogger('star_ros.bags')


@dataclass(frozen=True)
class BagMessage:
    """One deserialized message of a bag."""

    topic: str
    msgtype: str          # e.g. 'sensor_msgs/msg/JointState'
    log_time_ns: int      # the time the message was recorded (bag timestamp)
    msg: Any              # a rosbags dataclass with the same field names as the rclpy type
    bag: str              # path of the bag it came from


@dataclass(frozen=True)
class TopicInfo:
    """A topic as ``metadata.yaml`` lists it."""

    name: str             # as recorded, e.g. '/joint_states'
    msgtype: str
    count: int            # messages the metadata lists
    digest: str           # type_description_hash (RIHS01)
    offered_qos_profiles: list


def _yaml_load(text: str):
    import yaml
    return yaml.load(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))


def _read_metadata(path: Path) -> tuple[dict, dict[str, TopicInfo], list[Path]]:
    meta_file = path / 'metadata.yaml'
    if not meta_file.exists():
        has_storage = any(path.glob('*.db3')) or any(path.glob('*.mcap'))
        raise BagError(f'{path}: no metadata.yaml' + (
            ' (the recorder was killed before closing the bag? '
            f'`ros2 run star_ros bag_repair {path}` rebuilds it)' if has_storage
            else '; not a rosbag2 bag directory'))
    try:
        meta = _yaml_load(meta_file.read_text())['rosbag2_bagfile_information']
        topics = {}
        for entry in meta['topics_with_message_count']:
            tm = entry['topic_metadata']
            qos = tm.get('offered_qos_profiles') or []
            topics[tm['name']] = TopicInfo(tm['name'], tm['type'], int(entry['message_count']),
                                           tm.get('type_description_hash', ''),
                                           qos if isinstance(qos, list) else _yaml_load(qos) or [])
        files = [path / Path(f).name for f in meta['relative_file_paths']]
        storage = meta['storage_identifier']
    except Exception as exc:  # YAML errors, missing keys, wrong shapes
        raise BagError(f'{meta_file}: not rosbag2 metadata ({type(exc).__name__}: '
                       f'{" ".join(str(exc).split())})') from None
    if storage not in STORAGE_FORMATS:
        raise BagError(f'{path}: storage {storage!r} is not supported (only {STORAGE_FORMATS})')
    if meta.get('compression_mode') or meta.get('compression_format'):
        raise BagError(f'{path}: compressed bags are not supported '
                       f'({meta.get("compression_mode")} {meta.get("compression_format")}); '
                       f'`ros2 bag convert` writes an uncompressed copy')
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise BagError(f'{path}: storage file(s) missing: {", ".join(missing)}')
    return meta, topics, files


class BagReader:
    """One open bag: its topics (``metadata.yaml``) and its messages, from one open.

    ``allow_partial``: a topic whose storage holds fewer (or more) messages than the metadata
    lists is read with a warning instead of refused.
    """

    def __init__(self, path: str | Path, *, allow_partial: bool = False) -> None:
        self.path = Path(path)
        self.allow_partial = allow_partial
        if not self.path.exists():
            raise BagError(f'{self.path}: no such bag')
        if not self.path.is_dir():
            raise BagError(f'{self.path}: not a bag directory (a rosbag2 bag is a directory '
                           f'with metadata.yaml; pass the directory)')
        self.metadata, self.topics, self.files = _read_metadata(self.path)
        self.storage_identifier = self.metadata['storage_identifier']
        with self._storage_errors():
            self._storage = (Sqlite3Storage if self.storage_identifier == 'sqlite3'
                             else McapStorage)(self.files)
        self._counts: dict[str, int] | None = None     # per topic, counted when first needed
        self._stores: dict[int, Any] = {}
        self._checked: set[str] = set()
        self.warnings: list[str] = []

    @contextlib.contextmanager
    def _storage_errors(self):
        try:
            yield
        except sqlite3.Error as exc:
            raise BagError(f'{self.path}: bag is damaged or truncated (sqlite3: {exc})') from None
        except StorageDamage as exc:
            raise BagError(f'{self.path}: bag is damaged ({exc})') from None

    # topics ---------------------------------------------------------------------------------
    def topic_counts(self) -> dict[str, tuple[str, int]]:
        """``{topic: (msgtype, message count)}`` as the metadata lists them."""
        return {t: (i.msgtype, i.count) for t, i in self.topics.items()}

    def _select(self, topics: Iterable[str] | None) -> set[str]:
        if topics is None:
            return set(self.topics)
        by_name = {t.lstrip('/'): t for t in self.topics}
        topics = list(topics)
        missing = [t for t in topics if t.lstrip('/') not in by_name]
        if missing:
            raise BagError(f'{self.path}: missing topic(s) {", ".join(missing)}; '
                           f'the bag contains {describe_topics(self.topic_counts())}')
        return {by_name[t.lstrip('/')] for t in topics}

    def check_counts(self, topics: Iterable[str] | None = None) -> None:
        """Messages in storage against the metadata's count, per topic (see ``allow_partial``)."""
        wanted = self._select(topics) - self._checked
        if self._counts is None:
            with self._storage_errors():
                self._counts = self._storage.counts()
        stored = {}
        for c in self._storage.connections.values():
            stored.setdefault(c.topic, set()).add(c.msgtype)
        for t in sorted(wanted):
            if t in stored and stored[t] != {self.topics[t].msgtype}:
                raise BagError(f'{self.path}: topic {t}: metadata.yaml lists type '
                               f'{self.topics[t].msgtype}, the storage holds '
                               f'{", ".join(sorted(stored[t]))}')
        bad = [(t, self.topics[t].count, self._counts.get(t, 0)) for t in sorted(wanted)
               if self._counts.get(t, 0) != self.topics[t].count]
        if not bad:
            self._checked |= wanted
            return
        detail = '; '.join(f'topic {t}: metadata lists {want} messages, storage holds {have}'
                           for t, want, have in bad)
        problems = getattr(self._storage, 'problems', [])
        if problems:
            detail += f' ({"; ".join(problems)})'
        if not self.allow_partial:
            raise BagError(f'{self.path}: incomplete bag: {detail}; --allow-partial reads '
                           f'what is there')
        warning = f'{self.path}: incomplete bag, read anyway (--allow-partial): {detail}'
        self._checked |= wanted
        self.warnings.append(warning)
        log.warning('%s', warning)

    # messages -------------------------------------------------------------------------------
    def _records(self, topics):
        wanted = self._select(topics)
        self.check_counts(wanted)
        with self._storage_errors():
            yield from self._storage.records(wanted)

    def _store_for(self, c: Connection):
        key = id(c)
        store = self._stores.get(key)
        if store is None:
            store = self._stores[key] = self._resolve_store(c)
        return store

    def _resolve_store(self, c: Connection):
        main = typestore()
        ensure_types(c.msgtype)
        if c.msgtype in main.fielddefs and (not c.digest or installed_hash(c.msgtype) == c.digest):
            return main
        if c.definition:
            try:
                store = store_from_definition(c.msgtype, c.encoding, c.definition)
            except Exception as exc:
                raise BagError(f'{self.path}: topic {c.topic}: the bag\'s definition of '
                               f'{c.msgtype} does not parse ({" ".join(str(exc).split())})') from None
            if c.digest and store.hash_rihs01(c.msgtype) != c.digest:
                raise BagError(f'{self.path}: topic {c.topic}: type {c.msgtype} hash mismatch '
                               f'(definition in the bag does not give {c.digest})')
            return store
        if c.msgtype in main.fielddefs:
            return main
        raise BagError(f'{self.path}: topic {c.topic}: type {c.msgtype} is neither installed '
                       f'nor defined in the bag')

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Deserialized messages in log-time order; topic names compared without their
        leading slash; a missing topic raises :class:`BagError` listing what the bag has."""
        path = str(self.path)
        for c, ts, raw in self._records(topics):
            store = self._store_for(c)
            try:
                msg = store.deserialize_cdr(raw, c.msgtype)
            except Exception as exc:
                raise BagError(f'{self.path}: message on {c.topic} at {ts} ns does not decode '
                               f'as {c.msgtype} ({" ".join(str(exc).split())})') from None
            yield BagMessage(c.topic.lstrip('/'), c.msgtype, int(ts), msg, path)

    def raw(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """``(topic, msgtype, log_time_ns, cdr_bytes)`` in log-time order, undecoded (topic
        names keep their leading slash)."""
        for c, ts, raw in self._records(topics):
            yield c.topic, c.msgtype, int(ts), bytes(raw)

    def close(self) -> None:
        self._storage.close()

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bag(path: str | Path, *, allow_partial: bool = False) -> BagReader:
    """An open :class:`BagReader` (for topics and messages from one open)."""
    return BagReader(path, allow_partial=allow_partial)


def _reader(bag) -> tuple[BagReader, bool]:
    """(reader, whether we opened it here and must close it)."""
    return (bag, False) if isinstance(bag, BagReader) else (BagReader(bag), True)


def bag_topics(bag: str | Path | BagReader) -> dict[str, tuple[str, int]]:
    """``{topic: (msgtype, message count)}`` of one bag (a path or an open reader)."""
    reader, own = _reader(bag)
    try:
        return reader.topic_counts()
    finally:
        if own:
            reader.close()


def describe_topics(topics: dict[str, tuple[str, int]]) -> str:
    """A one-line listing of what a bag contains, for error messages."""
    if not topics:
        return 'no topics'
    return ', '.join(f'{t} [{mt}, {n} msgs]' for t, (mt, n) in sorted(topics.items()))


def read_messages(bag: str | Path | BagReader, topics: Iterable[str] | None = None
                  ) -> Iterator[BagMessage]:
    """Deserialized messages of one bag (a path, or a reader from :func:`open_bag`, which is
    left open) in log-time order; see :meth:`BagReader.messages`."""
    reader, own = _reader(bag)
    try:
        yield from reader.messages(topics)
    finally:
        if own:
            reader.close()


def read_raw(bag: str | Path | BagReader, topics: Iterable[str] | None = None
             ) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, log_time_ns, cdr_bytes)`` of one bag in log-time order, undecoded.

    For replaying a bag onto DDS exactly as recorded (rclpy publishers accept CDR bytes).
    """
    reader, own = _reader(bag)
    try:
        yield from reader.raw(topics)
    finally:
        if own:
            reader.close()
