"""``ros2 run star_ros bag_repair BAG...``: complete a bag whose writer was killed (like ``ros2 bag reindex``).

A recorder killed with SIGKILL (or a power cut) leaves its bag without ``metadata.yaml``,
and an MCAP file without summary and footer, maybe with a half-written last record.  For
each bag directory this:

* sqlite3: opens each ``.db3`` read-write (SQLite replays the write-ahead log the recorder
  left), folds the log into the file, and rebuilds ``metadata.yaml`` from its ``topics`` and
  ``messages`` tables;
* mcap: reads every complete record of each ``.mcap`` (``star_ros.bags.mcap``), writes the
  messages into a new, terminated MCAP file (summary, footer, message index) which replaces
  the old one (kept as ``<file>.unrepaired`` unless ``--no-backup``), and rebuilds
  ``metadata.yaml``.

A bag that has ``metadata.yaml`` is left alone unless ``--force`` (then its metadata is
rebuilt from what the storage holds: the counts the reader checks become what is readable).
One line per bag on stdout; errors as one line on stderr, exit status 2.
"""
from __future__ import annotations

import argparse
import os
import sqlite3
import sys
from dataclasses import dataclass
from pathlib import Path

NAME = 'bag_repair'


class RepairError(RuntimeError):
    pass


@dataclass
class _Topic:
    name: str
    msgtype: str
    digest: str
    qos: list
    count: int = 0


def _qos_list(text) -> list:
    import yaml
    if isinstance(text, list):
        return text
    try:
        value = yaml.safe_load(text or '[]')
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def _metadata(storage: str, files: list[Path], topics: list[_Topic], t_min: int, t_max: int,
              per_file: list[tuple[int, int, int]]) -> dict:
    """``metadata.yaml`` content as rosbag2 (version 9) and rosbags write it."""
    total = sum(t.count for t in topics)
    start = t_min if total else 0
    duration = max(0, t_max - t_min) if total else 0
    return {'rosbag2_bagfile_information': {
        'version': 9,
        'storage_identifier': storage,
        'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.msgtype, 'serialization_format': 'cdr',
                                'offered_qos_profiles': t.qos, 'type_description_hash': t.digest},
             'message_count': t.count} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': f.name, 'starting_time': {'nanoseconds_since_epoch': a},
                   'duration': {'nanoseconds': max(0, b - a)}, 'message_count': n}
                  for f, (a, b, n) in zip(files, per_file)],
        'custom_data': {'repaired_by': 'star_ros bag_repair'},
        'ros_distro': 'rosbags',
    }}


def _write_yaml(path: Path, content: dict) -> None:
    import yaml
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(yaml.safe_dump(content, sort_keys=False, default_flow_style=False))
    os.replace(tmp, path)


def repair_sqlite3(bag: Path, files: list[Path]) -> str:
    topics: dict[str, _Topic] = {}
    t_min, t_max, per_file = 2 ** 63 - 1, 0, []
    for f in files:
        try:
            db = sqlite3.connect(f)          # read-write: replays the WAL a kill left
            try:
                db.execute('PRAGMA journal_mode=DELETE')   # fold the WAL into the file
                ok = db.execute('PRAGMA quick_check').fetchone()[0]
                if ok != 'ok':
                    raise RepairError(f'{f}: sqlite3 integrity check failed ({ok})')
                cols = [r[1] for r in db.execute('PRAGMA table_info(topics)')]
                digest_col = 'type_description_hash' if 'type_description_hash' in cols else "''"
                by_id = {}
                for tid, name, mt, qos, digest in db.execute(
                        f'SELECT id, name, type, offered_qos_profiles, {digest_col} FROM topics'):
                    by_id[tid] = topics.setdefault(name, _Topic(name, mt, digest, _qos_list(qos)))
                a, b, n = db.execute('SELECT min(timestamp), max(timestamp), count(*) '
                                     'FROM messages').fetchone()
                for tid, count in db.execute(
                        'SELECT topic_id, count(*) FROM messages GROUP BY topic_id'):
                    if tid in by_id:
                        by_id[tid].count += count
            finally:
                db.close()
        except sqlite3.Error as exc:
            raise RepairError(f'{f}: not a readable sqlite3 file ({exc})') from None
        if n:
            t_min, t_max = min(t_min, a), max(t_max, b)
        per_file.append((a or 0, b or 0, n))
    ordered = list(topics.values())
    _write_yaml(bag / 'metadata.yaml', _metadata('sqlite3', files, ordered, t_min, t_max, per_file))
    return (f'metadata.yaml rebuilt from {", ".join(f.name for f in files)}: '
            + _summary(ordered))


def _summary(topics) -> str:
    return (f'{sum(t.count for t in topics)} messages on {len(topics)} topic(s) ('
            + ', '.join(f'{t.name}: {t.count}' for t in topics) + ')')


def _digest(msgtype: str, schema) -> str:
    """RIHS01 hash of a type: from the installed typestore, else from the schema in the file."""
    from .types import ensure_types, store_from_definition, typestore
    try:
        ensure_types(msgtype)
        if schema is not None and msgtype not in typestore().fielddefs:
            return store_from_definition(msgtype, schema.encoding,
                                         schema.data).hash_rihs01(msgtype)
        return typestore().hash_rihs01(msgtype)
    except Exception:
        return ''


def _rewrite_mcap(f: Path, content, backup: bool) -> tuple[list[_Topic], tuple[int, int, int]]:
    """A terminated MCAP file with the readable messages of ``content``, replacing ``f``."""
    from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                    MessageDefinitionFormat)
    from rosbags.rosbag2.enums import CompressionMode
    from rosbags.rosbag2.storage_mcap import McapWriter
    tmpdir = f.parent / f'.{f.stem}.repair'
    tmpdir.mkdir()
    writer = McapWriter(tmpdir, CompressionMode.NONE)
    conns, topics, seen_types = {}, [], set()
    for cid, ch in sorted(content.channels.items()):
        schema = content.schemas.get(ch.schema_id)
        if schema is None:
            continue                                   # no type: its messages cannot be read
        digest = ch.metadata.get('topic_type_hash') or _digest(schema.name, schema)
        fmt = (MessageDefinitionFormat.MSG if schema.encoding == 'ros2msg'
               else MessageDefinitionFormat.IDL)
        conn = Connection(id=len(conns) + 1, topic=ch.topic, msgtype=schema.name,
                          msgdef=MessageDefinition(fmt, schema.data), digest=digest, msgcount=0,
                          ext=ConnectionExtRosbag2('cdr', []), owner=None)
        if schema.name not in seen_types:
            writer.add_msgtype(conn)
            seen_types.add(schema.name)
        qos_text = ch.metadata.get('offered_qos_profiles', '')
        writer.add_connection(conn, qos_text)
        conns[cid] = conn
        topics.append(_Topic(ch.topic, schema.name, digest, _qos_list(qos_text)))
    by_cid = {cid: t for cid, t in zip(conns, topics)}
    t_min, t_max, n = 2 ** 63 - 1, 0, 0
    for cid, ts, data in content.messages:
        if cid in conns:
            writer.write(conns[cid], ts, data)
            by_cid[cid].count += 1
            t_min, t_max, n = min(t_min, ts), max(t_max, ts), n + 1
    import yaml
    span = ((t_min if n else 0), t_max, n)
    inner = _metadata('mcap', [f], topics, t_min, t_max, [span])['rosbag2_bagfile_information']
    writer.close(9, yaml.safe_dump(inner, sort_keys=False).strip())   # rosbag2's 'rosbag2' record
    if backup:
        os.replace(f, f.with_name(f.name + '.unrepaired'))
    os.replace(writer.path, f)
    tmpdir.rmdir()
    return topics, span


def repair_mcap(bag: Path, files: list[Path], backup: bool = True) -> str:
    from .mcap import McapDamage, scan_mcap
    topics: dict[str, _Topic] = {}
    per_file, notes = [], []
    for f in files:
        try:
            content = scan_mcap(f)
        except McapDamage as exc:
            raise RepairError(str(exc)) from None
        if content.problems:
            notes.append(f'{f.name}: {"; ".join(content.problems)}')
        file_topics, span = _rewrite_mcap(f, content, backup)
        for t in file_topics:
            if t.name in topics:
                topics[t.name].count += t.count
            else:
                topics[t.name] = t
        per_file.append(span)
    spans = [s for s in per_file if s[2]]
    t_min = min((s[0] for s in spans), default=0)
    t_max = max((s[1] for s in spans), default=0)
    ordered = list(topics.values())
    _write_yaml(bag / 'metadata.yaml', _metadata('mcap', files, ordered, t_min, t_max, per_file))
    return (f'recovered {_summary(ordered)} into a terminated {", ".join(f.name for f in files)}'
            + (f' [{"; ".join(notes)}]' if notes else '')
            + ('; originals kept as *.unrepaired' if backup else ''))


def repair_bag(bag: str | Path, *, force: bool = False, backup: bool = True) -> str:
    """Complete one bag directory; returns what was done (one line)."""
    bag = Path(bag)
    if not bag.is_dir():
        raise RepairError(f'{bag}: no such bag directory')
    if (bag / 'metadata.yaml').exists() and not force:
        raise RepairError(f'{bag}: has metadata.yaml already (nothing to repair; --force '
                          f'rebuilds it from what the storage holds)')
    db3, mcap = sorted(bag.glob('*.db3')), sorted(bag.glob('*.mcap'))
    if db3 and mcap:
        raise RepairError(f'{bag}: holds both .db3 and .mcap files; one storage per bag')
    if not db3 and not mcap:
        raise RepairError(f'{bag}: no .db3 or .mcap storage file')
    return repair_sqlite3(bag, db3) if db3 else repair_mcap(bag, mcap, backup)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='ros2 run star_ros bag_repair',
                                 description=__doc__.split('\n\n', 1)[1].strip(),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bags', nargs='+', metavar='BAG', help='bag directories')
    ap.add_argument('--force', action='store_true',
                    help='rebuild metadata.yaml even where it exists')
    ap.add_argument('--no-backup', action='store_true',
                    help='do not keep the unrepaired MCAP file beside the repaired one')
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    status = 0
    for b in args.bags:
        try:
            print(f'{b}: {repair_bag(b, force=args.force, backup=not args.no_backup)}')
        except (RepairError, OSError) as exc:
            print(f'{NAME}: error: {" ".join(str(exc).split())}', file=sys.stderr)
            status = 2
    return status


if __name__ == '__main__':
    sys.exit(main())
