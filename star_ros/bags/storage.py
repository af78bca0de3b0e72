"""The storage files of a bag, read-only: sqlite3 (``.db3``) and MCAP, for ``star_ros.bags.BagReader``.

Each storage gives its connections (topic, type, hash, the definition it carries), the
number of messages it holds per topic (checked against ``metadata.yaml`` by the reader) and
its records in log-time order.
"""
from __future__ import annotations

import heapq
import sqlite3
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

STORAGE_FORMATS = ('sqlite3', 'mcap')


class StorageDamage(RuntimeError):
    """A storage file that cannot be opened at all (the message names the file)."""


@dataclass
class Connection:
    topic: str
    msgtype: str
    digest: str
    encoding: str         # of the definition: 'ros2msg' | 'ros2idl' | ''
    definition: str


class Sqlite3Storage:
    """The ``.db3`` files of a bag (read-only, immutable: nothing is locked or written)."""

    def __init__(self, files: list[Path]):
        self.dbs = []
        self.connections: dict[tuple[int, int], Connection] = {}   # (file, topic id)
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
                self.connections[(i, tid)] = Connection(name, mt, digest, enc, text)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for i, db in enumerate(self.dbs):
            for tid, n in db.execute('SELECT topic_id, count(*) FROM messages GROUP BY topic_id'):
                c = self.connections.get((i, tid))
                if c is not None:
                    out[c.topic] = out.get(c.topic, 0) + n
        return out

    def records(self, topics: set[str]) -> Iterator[tuple[Connection, int, bytes]]:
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


class McapStorage:
    """The ``.mcap`` files of a bag, scanned once, when first needed (``star_ros.bags.mcap``):
    a reader asked only for the topic list never reads the messages."""

    def __init__(self, files: list[Path]):
        self.files = files
        self.connections: dict[tuple[int, int], Connection] = {}
        self.problems: list[str] = []
        self.messages: list | None = None

    def _load(self) -> list:
        if self.messages is not None:
            return self.messages
        from .mcap import McapDamage, scan_mcap
        per_file = []
        for i, f in enumerate(self.files):
            try:
                content = scan_mcap(f)
            except McapDamage as exc:
                raise StorageDamage(str(exc)) from None
            self.problems += [f'{f.name}: {p}' for p in content.problems]
            for cid, ch in content.channels.items():
                schema = content.schemas.get(ch.schema_id)
                self.connections[(i, cid)] = Connection(
                    ch.topic, schema.name if schema else '', ch.metadata.get('topic_type_hash', ''),
                    schema.encoding if schema else '', schema.data if schema else '')
            msgs = [(ts, (i, cid), data) for cid, ts, data in content.messages
                    if (i, cid) in self.connections]
            msgs.sort(key=lambda r: r[0])      # stable: file order among equal log times
            per_file.append(msgs)
        self.messages = list(heapq.merge(*per_file, key=lambda r: r[0]))
        return self.messages

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for _, key, _ in self._load():
            t = self.connections[key].topic
            out[t] = out.get(t, 0) + 1
        return out

    def records(self, topics: set[str]) -> Iterator[tuple[Connection, int, bytes]]:
        messages = self._load()
        conns = self.connections
        for ts, key, data in messages:
            c = conns[key]
            if c.topic in topics:
                yield c, ts, data

    def close(self):
        self.messages = []
