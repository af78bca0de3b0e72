"""rosbag2 reading and writing (pure Python, no rclpy): the recorder's, the simulator's and the trainer's.

Writing goes through ``rosbags``' writer with a durable layer (:class:`BagWriter`): sqlite3
transactions are committed, and MCAP chunks written out, at least every ``flush_period``
seconds, so a writer killed with SIGKILL loses at most that window; ``star_ros.bag_repair``
then rebuilds ``metadata.yaml`` (and an MCAP file's summary).  Reading (:class:`BagReader`)
opens a bag once: ``metadata.yaml`` parsed with PyYAML's C loader, sqlite3 through the
standard library, MCAP through ``star_ros.bag_mcap`` (which also reads files a kill left
unterminated); messages decode with one process-wide typestore (:func:`typestore`: the
Jazzy types of ``rosbags``, ``star_ros_interfaces``, and any ``.msg`` installed under the
ament index once :func:`ensure_types` asked for it).  Per topic, the messages the storage holds are checked against
the count ``metadata.yaml`` lists: a bag that lost messages is refused with the numbers,
or read with ``allow_partial=True`` and a warning.
"""
from __future__ import annotations

import functools
import heapq
import logging
import os
import sqlite3
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

__all__ = [
    'BagError', 'BagMessage', 'BagReader', 'BagWriter', 'STORAGE_FORMATS', 'TopicInfo',
    'bag_topics', 'describe_topics', 'ensure_types', 'installed_msg_files', 'open_bag', 'qos_from_rclpy',
    'read_messages', 'read_raw', 'register_msg_files', 'typestore',
]

STORAGE_FORMATS = ('sqlite3', 'mcap')
DEFAULT_FLUSH_PERIOD = 0.1      # s: the most a SIGKILL loses of what the writer was given
log = logging.getLogger('star_ros.bagio')


class BagError(RuntimeError):
    """A bag could not be read or written; the message names the bag and the reason."""


# -- types -----------------------------------------------------------------------------------

def installed_msg_files() -> dict[str, Path]:
    """``{'pkg/msg/Name': path}`` of the ``.msg`` files of every package in the ament index
    (``share/ament_index/resource_index/packages`` under each ``AMENT_PREFIX_PATH`` entry
    and this interpreter's prefix, i.e. the venv)."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    found: dict[str, Path] = {}
    for prefix in dict.fromkeys(prefixes):
        index = Path(prefix, 'share', 'ament_index', 'resource_index', 'packages')
        if not index.is_dir():
            continue
        for pkg in sorted(os.listdir(index)):
            for f in sorted(Path(prefix, 'share', pkg, 'msg').glob('*.msg')):
                found.setdefault(f'{pkg}/msg/{f.stem}', f)
    return found


def _referenced_types(fielddefs) -> set[str]:
    """Message type names a parsed definition refers to (nested, array and sequence fields)."""
    out: set[str] = set()

    def walk(obj):
        if isinstance(obj, str):
            if obj.count('/') == 2:
                out.add(obj)
        elif isinstance(obj, (tuple, list)):
            for x in obj:
                walk(x)
    for _, fields in fielddefs.values():
        for _, desc in fields:
            walk(desc)
    return out


def register_msg_files(files: dict[str, Path], store=None, names: Iterable[str] | None = None
                       ) -> list[str]:
    """Register types from ``{'pkg/msg/Name': .msg path}`` that the store does not have yet
    (all of them, or ``names`` and the types they refer to); returns one line per type that
    could not be registered (its definition does not parse or refers to an unknown type)."""
    from rosbags.typesys import get_types_from_msg
    store = typestore() if store is None else store
    todo = list(files if names is None else names)
    parsed: dict[str, tuple] = {}
    problems = []
    while todo:
        name = todo.pop()
        if name in store.fielddefs or name in parsed:
            continue
        path = files.get(name)
        if path is None:
            problems.append(f'{name}: no .msg definition installed')
            continue
        try:
            types = get_types_from_msg(Path(path).read_text(), name)
        except Exception as exc:  # a malformed .msg: skip the type, say why
            problems.append(f'{name} ({path}): {" ".join(str(exc).split())}')
            continue
        parsed.update(types)
        todo.extend(_referenced_types(types))
    # rosbags registers dangling references without complaint: keep out every type that
    # refers (through any chain) to a type neither in the store nor parsed here
    refs = {name: _referenced_types({name: d}) for name, d in parsed.items()}
    bad: dict[str, str] = {}
    changed = True
    while changed:
        changed = False
        for name, wanted in refs.items():
            if name in bad:
                continue
            lacking = next((r for r in sorted(wanted) if r in bad or (
                r not in parsed and r not in store.fielddefs)), None)
            if lacking is not None:
                bad[name] = lacking
                changed = True
    problems += [f'{name}: refers to {r}, which is not available' for name, r in bad.items()]
    good = {name: d for name, d in parsed.items() if name not in bad}
    if good:
        store.register(good)
    return problems


OWN_PACKAGES = ('star_ros_interfaces',)   # registered when the typestore is made


@functools.lru_cache(maxsize=1)
def _installed() -> dict[str, Path]:
    return installed_msg_files()


@functools.lru_cache(maxsize=1)
def typestore():
    """The process-wide typestore: ROS 2 Jazzy types, this project's own interface types, and
    any other installed type once :func:`ensure_types` asked for it (a full ROS install has
    ~1000 definitions, ~2 ms each to parse: only those used are)."""
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    own = [n for n in _installed() if n.split('/')[0] in OWN_PACKAGES]
    for line in register_msg_files(_installed(), store, own):
        log.warning('message type not registered: %s', line)
    return store


def ensure_types(*msgtypes: str) -> list[str]:
    """Register installed types (and what they refer to) that the typestore lacks; returns
    the problems, one line per type that is not installed or does not parse."""
    missing = [m for m in msgtypes if m not in typestore().fielddefs]
    if not missing:
        return []
    return register_msg_files(_installed(), typestore(), missing)


@functools.lru_cache(maxsize=None)
def _installed_hash(msgtype: str) -> str:
    return typestore().hash_rihs01(msgtype)


@functools.lru_cache(maxsize=64)
def _store_from_definition(msgtype: str, encoding: str, text: str):
    """A typestore of the definition a bag carries (types of another version or unknown here)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
    store = get_typestore(Stores.EMPTY)
    if encoding == 'ros2msg':
        types = get_types_from_msg(text, msgtype)
    else:
        sep = '=' * 80 + '\n'
        types = {}
        for part in (text.split(sep)[1:] if text.startswith(sep + 'IDL: ') else [text]):
            types.update(get_types_from_idl(part.split('\n', 1)[1] if part.startswith('IDL: ')
                                            else part))
    store.register(types)
    return store


def qos_from_rclpy(profile) -> Any:
    """A ``rosbags`` Qos (what ``metadata.yaml`` stores as offered_qos_profiles) of an rclpy
    QoSProfile, e.g. ``TopicEndpointInfo.qos_profile`` of a publisher."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def dur(d):
        return QosTime(*divmod(int(d.nanoseconds), 1_000_000_000))
    return Qos(QosHistory(int(profile.history)), int(profile.depth),
               QosReliability(int(profile.reliability)), QosDurability(int(profile.durability)),
               dur(profile.deadline), dur(profile.lifespan), QosLiveliness(int(profile.liveliness)),
               dur(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


# -- writing ---------------------------------------------------------------------------------

class BagWriter:
    """Write a rosbag2 bag (sqlite3 or mcap) message by message, durably.

    ``with BagWriter(path) as bag: bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')``
    then ``bag.write(topic, stamp_ns, msg)`` for a rosbags message, or ``bag.write_raw`` for
    CDR bytes received from DDS.  What was written is on disk (in the OS, not fsync'ed) at most
    ``flush_period`` seconds later: sqlite3 in WAL mode commits a transaction, MCAP closes its
    chunk (each chunk ≤ 1 MiB, as rosbags writes them) and flushes the file.  A long-running
    writer calls :meth:`tick` from its loop so a pause in the input does not hold a batch back.
    ``close()`` writes ``metadata.yaml`` (and the MCAP summary); a writer killed before that
    leaves a bag ``star_ros.bag_repair`` completes.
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


# -- reading ---------------------------------------------------------------------------------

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


@dataclass
class _Connection:
    topic: str
    msgtype: str
    digest: str
    encoding: str         # of the definition: 'ros2msg' | 'ros2idl' | ''
    definition: str


class _Sqlite3Storage:
    """The ``.db3`` files of a bag (read-only, immutable: nothing is locked or written)."""

    def __init__(self, files: list[Path]):
        self.dbs = []
        self.connections: dict[tuple[int, int], _Connection] = {}   # (file, topic id)
        for i, f in enumerate(files):
            db = sqlite3.connect(f'file:{f}?immutable=1', uri=True)
            self.dbs.append(db)
            cols = [r[1] for r in db.execute('PRAGMA table_info(topics)')]
            defs = {}
            if db.execute("SELECT 1 FROM sqlite_master WHERE name='message_definitions'"
                          ).fetchone():
                defs = {r[0]: (r[1], r[2]) for r in db.execute(
                    'SELECT topic_type, encoding, encoded_message_definition '
                    'FROM message_definitions')}
            digest_col = 'type_description_hash' if 'type_description_hash' in cols else "''"
            for tid, name, mt, digest in db.execute(
                    f'SELECT id, name, type, {digest_col} FROM topics'):
                enc, text = defs.get(mt, ('', ''))
                self.connections[(i, tid)] = _Connection(name, mt, digest, enc, text)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for i, db in enumerate(self.dbs):
            for tid, n in db.execute('SELECT topic_id, count(*) FROM messages GROUP BY topic_id'):
                c = self.connections.get((i, tid))
                if c is not None:
                    out[c.topic] = out.get(c.topic, 0) + n
        return out

    def records(self, topics: set[str]) -> Iterator[tuple[_Connection, int, bytes]]:
        def one(i, db):
            ids = [tid for (j, tid), c in self.connections.items() if j == i and c.topic in topics]
            if not ids:
                return
            q = (f'SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN '
                 f'({",".join("?" * len(ids))}) ORDER BY timestamp, id')
            for tid, ts, data in db.execute(q, ids):
                yield self.connections[(i, tid)], ts, data
        yield from heapq.merge(*(one(i, db) for i, db in enumerate(self.dbs)),
                               key=lambda r: r[1])

    def close(self):
        for db in self.dbs:
            db.close()


class _McapStorage:
    """The ``.mcap`` files of a bag, scanned once (``star_ros.bag_mcap``)."""

    def __init__(self, files: list[Path]):
        from .bag_mcap import McapDamage, scan_mcap
        self.connections: dict[tuple[int, int], _Connection] = {}
        self.problems: list[str] = []
        per_file = []
        for i, f in enumerate(files):
            try:
                content = scan_mcap(f)
            except McapDamage as exc:
                raise BagError(str(exc)) from None
            self.problems += [f'{f.name}: {p}' for p in content.problems]
            for cid, ch in content.channels.items():
                schema = content.schemas.get(ch.schema_id)
                self.connections[(i, cid)] = _Connection(
                    ch.topic, schema.name if schema else '', ch.metadata.get('topic_type_hash', ''),
                    schema.encoding if schema else '', schema.data if schema else '')
            msgs = [(ts, (i, cid), data) for cid, ts, data in content.messages
                    if (i, cid) in self.connections]
            msgs.sort(key=lambda r: r[0])      # stable: file order among equal log times
            per_file.append(msgs)
        self.messages = list(heapq.merge(*per_file, key=lambda r: r[0]))

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for _, key, _ in self.messages:
            t = self.connections[key].topic
            out[t] = out.get(t, 0) + 1
        return out

    def records(self, topics: set[str]) -> Iterator[tuple[_Connection, int, bytes]]:
        conns = self.connections
        for ts, key, data in self.messages:
            c = conns[key]
            if c.topic in topics:
                yield c, ts, data

    def close(self):
        self.messages = []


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
        try:
            self._storage = (_Sqlite3Storage if self.storage_identifier == 'sqlite3'
                             else _McapStorage)(self.files)
            self._counts = self._storage.counts()
        except sqlite3.Error as exc:
            raise BagError(f'{self.path}: bag is damaged or truncated (sqlite3: {exc})') from None
        self._stores: dict[int, Any] = {}
        self._checked: set[str] = set()
        self.warnings: list[str] = []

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
        self._checked |= wanted
        bad = [(t, self.topics[t].count, self._counts.get(t, 0)) for t in sorted(wanted)
               if self._counts.get(t, 0) != self.topics[t].count]
        if not bad:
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
        self.warnings.append(warning)
        log.warning('%s', warning)

    # messages -------------------------------------------------------------------------------
    def _records(self, topics):
        wanted = self._select(topics)
        self.check_counts(wanted)
        try:
            yield from self._storage.records(wanted)
        except sqlite3.Error as exc:
            raise BagError(f'{self.path}: bag is damaged or truncated (sqlite3: {exc})') from None

    def _store_for(self, c: _Connection):
        key = id(c)
        store = self._stores.get(key)
        if store is None:
            store = self._stores[key] = self._resolve_store(c)
        return store

    def _resolve_store(self, c: _Connection):
        main = typestore()
        ensure_types(c.msgtype)
        if c.msgtype in main.fielddefs and (not c.digest or _installed_hash(c.msgtype) == c.digest):
            return main
        if c.definition:
            try:
                store = _store_from_definition(c.msgtype, c.encoding, c.definition)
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
