"""star_ros.bags without DDS: installed types, per-topic count checks, damaged bags, one open per bag, repair."""
import importlib.util
import json
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_helpers import PY, TINY_TYPES, Factory, tiny_episode, tiny_stream
from star_ros import bags
from star_ros.bags import types as bag_types
from star_ros.bags.repair import RepairError, repair_bag

HAVE_INTERFACES = importlib.util.find_spec('star_ros_interfaces') is not None
needs_interfaces = pytest.mark.skipif(not HAVE_INTERFACES,
                                      reason='star_ros_interfaces is not installed in this env')


def _tiny(tmp_path, name='bag', storage='sqlite3', n_eps=4, **kw):
    rng = np.random.default_rng(5)
    eps = [tiny_episode(rng, T=40) for _ in range(n_eps)]
    path = tmp_path / name
    with bags.BagWriter(path, storage=storage, **kw) as bag:
        for topic, mt in TINY_TYPES.items():
            bag.add_topic('/' + topic, mt)
        for topic, ns, msg in tiny_stream(eps, Factory('rosbags')):
            bag.write('/' + topic, ns, msg)
    return path


def _spec(tmp_path):
    from ros_helpers import TINY_SPEC
    f = tmp_path / 'tiny.yaml'
    f.write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    return f


def _one_line_error(exc_info):
    msg = str(exc_info.value)
    assert '\n' not in msg, msg
    return msg


# -- types -----------------------------------------------------------------------------------

def test_installed_msg_files_come_from_the_ament_index():
    files = bags.installed_msg_files()
    assert files['std_msgs/msg/Int32'].name == 'Int32.msg'
    assert all(p.parent.name == 'msg' and p.parent.parent.name == name.split('/')[0]
               for name, p in files.items())


@needs_interfaces
def test_star_ros_interfaces_types_are_registered_with_rosidl_hashes():
    files = bags.installed_msg_files()
    for name in ('PhaseEstimate', 'PhaseChange', 'StatePrediction'):
        mt = f'star_ros_interfaces/msg/{name}'
        assert mt in bags.typestore().fielddefs
        # the hash rosidl computed at build time (share/<pkg>/msg/<Name>.json)
        info = json.loads(files[mt].with_suffix('.json').read_text())
        want = next(h['hash_string'] for h in info['type_hashes'] if h['type_name'] == mt)
        assert bags.typestore().hash_rihs01(mt) == want


def test_a_new_msg_file_registers(tmp_path):
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    good = tmp_path / 'Reading.msg'
    good.write_text('std_msgs/Header header\nfloat64[] values  # units\nstring label\n')
    bad = tmp_path / 'Broken.msg'
    bad.write_text('float64[ values\n')
    problems = bags.register_msg_files(
        {'my_pkg/msg/Reading': good, 'other_pkg/msg/Broken': bad}, store)
    assert 'my_pkg/msg/Reading' in store.fielddefs
    assert 'other_pkg/msg/Broken' not in store.fielddefs
    assert len(problems) == 1 and 'other_pkg/msg/Broken' in problems[0]


def test_installed_types_register_on_first_use_with_what_they_refer_to(tmp_path, monkeypatch):
    prefix = tmp_path / 'install'
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'probe_msgs').touch()
    msg = prefix / 'share' / 'probe_msgs' / 'msg'
    msg.mkdir(parents=True)
    (msg / 'Reading.msg').write_text('std_msgs/Header header\nInner[] inner\n')
    (msg / 'Inner.msg').write_text('float64 value  # N\n')
    (msg / 'Orphan.msg').write_text('NotThere x\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    bag_types._installed.cache_clear()
    try:
        assert 'probe_msgs/msg/Reading' not in bags.typestore().fielddefs   # not parsed yet
        assert bags.ensure_types('probe_msgs/msg/Reading') == []
        assert 'probe_msgs/msg/Inner' in bags.typestore().fielddefs
        problems = bags.ensure_types('probe_msgs/msg/Orphan', 'nope_msgs/msg/X')
        assert any('nope_msgs/msg/X: no .msg definition installed' in p for p in problems)
        assert 'probe_msgs/msg/Orphan' not in bags.typestore().fielddefs
        # and a bag of the new type round-trips
        T = bags.typestore().types
        with bags.BagWriter(tmp_path / 'b') as bag:
            bag.add_topic('/r', 'probe_msgs/msg/Reading')
            bag.write('/r', 1, T['probe_msgs/msg/Reading'](
                header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
                    sec=1, nanosec=2), frame_id=''),
                inner=[T['probe_msgs/msg/Inner'](value=2.5)]))
        (m,) = list(bags.read_messages(tmp_path / 'b'))
        assert m.msg.inner[0].value == 2.5
        with pytest.raises(bags.BagError, match='unknown message type probe_msgs/msg/Orphan'):
            with bags.BagWriter(tmp_path / 'c') as bag:
                bag.add_topic('/o', 'probe_msgs/msg/Orphan')
    finally:
        bag_types._installed.cache_clear()


@needs_interfaces
@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_custom_types_round_trip(tmp_path, storage):
    T = bags.typestore().types
    stamp = T['builtin_interfaces/msg/Time'](sec=3, nanosec=5)
    msg = T['star_ros_interfaces/msg/PhaseEstimate'](
        header=T['std_msgs/msg/Header'](stamp=stamp, frame_id='w'), phase_names=['a', 'b'],
        posterior=np.array([0.25, 0.75]), prior=np.array([0.5, 0.5]), most_likely=1,
        switch_probability=0.1, log_likelihood=-2.5, episode=2, step=7)
    with bags.BagWriter(tmp_path / 'b', storage=storage) as bag:
        bag.add_topic('/phase', 'star_ros_interfaces/msg/PhaseEstimate')
        bag.write('/phase', 10, msg)
    (got,) = list(bags.read_messages(tmp_path / 'b'))
    assert got.msgtype == 'star_ros_interfaces/msg/PhaseEstimate'
    assert list(got.msg.phase_names) == ['a', 'b'] and got.msg.posterior.tolist() == [0.25, 0.75]
    assert (got.msg.most_likely, got.msg.episode, got.msg.step) == (1, 2, 7)
    # rosbags reads it too (the definition travels in the bag)
    from rosbags.highlevel import AnyReader
    with AnyReader([tmp_path / 'b']) as r:
        (c, _, raw), = list(r.messages())
        assert r.deserialize(raw, c.msgtype).step == 7


# -- counts against metadata -------------------------------------------------------------

def _zero_4k_mid_file(bag):
    f = next(bag.glob('*.mcap'))
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = bytes(4096)
    f.write_bytes(bytes(data))


def test_zeroed_4k_mcap_refused_with_the_numbers_or_kept_with_allow_partial(tmp_path, caplog):
    # chunks of ~0.1 s of writing, like the recorder's: several chunks in the file
    bag = _tiny(tmp_path, storage='mcap', flush_period=0.0)
    meta = bags.bag_topics(bag)
    assert meta['/hand_pose'][1] == 164
    _zero_4k_mid_file(bag)
    with pytest.raises(bags.BagError) as exc:
        list(bags.read_messages(bag))
    msg = _one_line_error(exc)
    assert 'incomplete bag' in msg and 'topic /hand_pose: metadata lists 164 messages, ' \
                                        'storage holds' in msg, msg
    held = {t: int(msg.split(f'topic {t}: metadata lists ')[1].split('storage holds ')[1]
                   .split()[0].rstrip(';')) for t in ('/hand_pose', '/command')}
    assert all(0 < n < 164 for n in held.values()), held
    reader = bags.open_bag(bag, allow_partial=True)
    with caplog.at_level('WARNING', logger='star_ros.bags'):
        got = list(reader.messages(['hand_pose']))
    assert len(got) == held['/hand_pose']
    assert any('--allow-partial' in r.message and '/hand_pose' in r.message
               for r in caplog.records)


def test_mcap_chunk_crcs_are_checked_when_present(tmp_path):
    """rosbag2 (the mcap C++ library) writes chunk CRCs, rosbags writes 0: with CRCs, a
    flipped payload byte costs its chunk and the count check says so."""
    import struct
    import zlib
    from star_ros.bags import mcap as bag_mcap
    bag = _tiny(tmp_path, storage='mcap', n_eps=1, flush_period=0.0)
    f = next(bag.glob('*.mcap'))
    data = bytearray(f.read_bytes())
    chunks = []
    for op, rec, pos in bag_mcap._records(memoryview(data), 8, len(data)):
        if op == bag_mcap.OP_FOOTER:
            break
        if op == bag_mcap.OP_CHUNK:
            chunks.append((pos, bytes(bag_mcap._chunk_records(rec))))
    for pos, records in chunks:             # give every chunk its CRC, as rosbag2 does
        struct.pack_into('<I', data, pos + 9 + 24, zlib.crc32(records))
    f.write_bytes(bytes(data))
    assert len(list(bags.read_raw(bag))) == 41 * 3 - 1
    pos, records = chunks[len(chunks) // 2]
    # chunk content: 3 u64 + u32 CRC + compression '' (u32) + records length (u64) = 40 bytes
    data[pos + 9 + 40 + len(records) - 1] ^= 0xFF       # the last byte of its last message
    f.write_bytes(bytes(data))
    with pytest.raises(bags.BagError) as exc:
        list(bags.read_raw(bag))
    msg = _one_line_error(exc)
    assert 'chunk CRC mismatch' in msg and 'storage holds' in msg, msg


def test_trainer_refuses_a_zeroed_mcap_and_allow_partial_trains_with_a_warning(tmp_path):
    bag = _tiny(tmp_path, storage='mcap', flush_period=0.0)
    _zero_4k_mid_file(bag)
    spec = _spec(tmp_path)
    args = [PY, '-m', 'star_ros.nodes.trainer', str(bag), '--task', str(spec), '--phases', '2',
            '--restarts', '1', '--out', str(tmp_path / 'm.npz')]
    p = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith('trainer: error: ') and \
        'metadata lists 164 messages, storage holds' in lines[0], p.stderr
    assert not (tmp_path / 'm.npz').exists()
    p = subprocess.run(args + ['--allow-partial'], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert 'incomplete bag, read anyway (--allow-partial)' in p.stderr
    assert (tmp_path / 'm.npz').exists()


def test_sqlite3_rows_missing_refused(tmp_path):
    bag = _tiny(tmp_path)
    db = sqlite3.connect(next(bag.glob('*.db3')))
    db.execute('DELETE FROM messages WHERE id % 10 = 0 AND topic_id = 2')
    db.commit()
    db.close()
    with pytest.raises(bags.BagError) as exc:
        list(bags.read_messages(bag, topics=['command']))
    assert 'topic /command: metadata lists 164 messages, storage holds 148' in _one_line_error(exc)
    # the other topics are whole: reading them alone is fine
    assert len(list(bags.read_messages(bag, topics=['hand_pose']))) == 164


# -- damaged bags: one line each ------------------------------------------------------------

@pytest.mark.parametrize('damage', ['truncated', 'zeroed', 'no_metadata', 'bad_metadata',
                                    'undecodable', 'not_a_dir', 'missing_file', 'wrong_type'])
@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_damaged_bags_refused_in_one_line(tmp_path, storage, damage):
    bag = _tiny(tmp_path, storage=storage, n_eps=1)
    f = next(p for p in bag.iterdir() if p.suffix in ('.db3', '.mcap'))
    target = bag
    if damage == 'truncated':
        f.write_bytes(f.read_bytes()[:f.stat().st_size // 2])
    elif damage == 'zeroed':
        f.write_bytes(bytes(f.stat().st_size))
    elif damage == 'no_metadata':
        (bag / 'metadata.yaml').unlink()
    elif damage == 'bad_metadata':
        (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2\n')
    elif damage == 'missing_file':
        f.unlink()
    elif damage == 'wrong_type':      # metadata.yaml edited to claim another type
        meta = bag / 'metadata.yaml'
        meta.write_text(meta.read_text().replace('geometry_msgs/msg/PoseStamped',
                                                 'geometry_msgs/msg/PointStamped'))
    elif damage == 'not_a_dir':
        target = f
    elif damage == 'undecodable':
        bag = tmp_path / 'garbage'
        with bags.BagWriter(bag, storage=storage) as w:
            w.add_topic('/p', 'geometry_msgs/msg/PoseStamped')
            w.write_raw('/p', 1, b'\x00\x01\x00\x00\xff\xff')
        target = bag
    with pytest.raises(bags.BagError) as exc:
        list(bags.read_messages(target))
    msg = _one_line_error(exc)
    assert str(target) in msg
    expect = {'truncated': ('incomplete', 'damaged', 'truncated'),
              'zeroed': ('damaged', 'MCAP', 'not'), 'no_metadata': ('bag_repair',),
              'bad_metadata': ('not rosbag2 metadata',), 'missing_file': ('missing',),
              'not_a_dir': ('not a bag directory',), 'undecodable': ('does not decode',),
              'wrong_type': ('metadata.yaml lists type geometry_msgs/msg/PointStamped, the '
                             'storage holds geometry_msgs/msg/PoseStamped',)}[damage]
    assert any(e in msg for e in expect), msg


# -- reading speed: one open per bag ------------------------------------------------------

def test_load_bag_opens_each_bag_once(tmp_path, monkeypatch):
    from star_ros.assembler import load_bag
    bag = _tiny(tmp_path)
    opened = []
    real = bags.BagReader.__init__

    def counting(self, path, **kw):
        opened.append(Path(path))
        real(self, path, **kw)
    monkeypatch.setattr(bags.BagReader, '__init__', counting)
    res = load_bag(bag, _spec(tmp_path))
    assert len(res.episodes) == 4 and opened == [bag]


# -- repair ------------------------------------------------------------------------------------

KILLED_WRITER = r'''
import os, sys, time
from star_ros.bags import BagWriter, typestore
T = typestore().types
w = BagWriter(sys.argv[1], storage=sys.argv[2], flush_period=0.05)
w.add_topic('/a', 'std_msgs/msg/Int32')
for i in range(2000):
    w.write('/a', 1000 + i, T['std_msgs/msg/Int32'](data=i))
    if i % 100 == 99:
        time.sleep(0.06)      # longer than flush_period: everything so far reaches the file
time.sleep(0.06)
w.tick()                      # what the recorder's spin loop does while no message comes
for i in range(2000, 2005):   # within the last flush_period: the window a kill may lose
    w.write('/a', 1000 + i, T['std_msgs/msg/Int32'](data=i))
os._exit(0)                   # no close(): like SIGKILL, nothing written at exit
'''


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_repair_completes_a_bag_whose_writer_died(tmp_path, storage):
    bag = tmp_path / 'killed'
    p = subprocess.run([PY, '-c', KILLED_WRITER, str(bag), storage], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert not (bag / 'metadata.yaml').exists()
    if storage == 'mcap':       # a torn last record, as a kill mid-write leaves
        f = next(bag.glob('*.mcap'))
        f.write_bytes(f.read_bytes() + b'\x06\xff\x00\x00\x00\x00\x00\x00\x00partial')
    with pytest.raises(bags.BagError, match='bag_repair'):
        list(bags.read_messages(bag))
    out = subprocess.run([PY, '-m', 'star_ros.bags.repair', str(bag)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert '2000 messages on 1 topic(s) (/a: 2000)' in out.stdout, out.stdout
    vals = [m.msg.data for m in bags.read_messages(bag)]
    assert vals == list(range(2000))        # all flushed batches, in order, nothing doubled
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:              # and an independent reader agrees
        assert sum(1 for _ in r.messages()) == 2000
    with pytest.raises(RepairError, match='has metadata.yaml already'):
        repair_bag(bag)


def test_repair_errors_are_one_line(tmp_path):
    (tmp_path / 'empty').mkdir()
    p = subprocess.run([PY, '-m', 'star_ros.bags.repair', str(tmp_path / 'empty'),
                        str(tmp_path / 'nope')], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 2 and all(l.startswith('bag_repair: error: ') for l in lines)
    assert 'no .db3 or .mcap' in lines[0] and 'no such bag directory' in lines[1]


def test_a_type_neither_installed_nor_defined_in_the_bag_is_refused(tmp_path):
    bag = tmp_path / 'ghost'
    T = bags.typestore().types
    with bags.BagWriter(bag) as w:
        w.add_topic('/g', 'std_msgs/msg/Int32')
        w.write('/g', 1, T['std_msgs/msg/Int32'](data=1))
    db = sqlite3.connect(next(bag.glob('*.db3')))
    db.execute("UPDATE topics SET type = 'ghost_msgs/msg/Ghost', type_description_hash = ''")
    db.execute('DELETE FROM message_definitions')
    db.commit()
    db.close()
    meta = bag / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('std_msgs/msg/Int32', 'ghost_msgs/msg/Ghost'))
    with pytest.raises(bags.BagError) as exc:
        list(bags.read_messages(bag))
    assert 'topic /g: type ghost_msgs/msg/Ghost is neither installed nor defined in the bag' \
        in _one_line_error(exc)
    assert len(list(bags.read_raw(bag))) == 1      # the bytes are still there, undecoded


def test_repair_force_keeps_what_a_damaged_mcap_still_holds(tmp_path):
    bag = _tiny(tmp_path, storage='mcap', flush_period=0.0)
    _zero_4k_mid_file(bag)
    with pytest.raises(bags.BagError, match='incomplete bag') as exc:
        list(bags.read_raw(bag))
    held = int(str(exc.value).split('topic /hand_pose: metadata lists 164 messages, storage holds ')
               [1].split()[0].rstrip(';'))
    with pytest.raises(RepairError, match='--force'):
        repair_bag(bag)
    line = repair_bag(bag, force=True)
    assert 'unreadable' in line and f'/hand_pose: {held}' in line, line
    assert len(list(bags.read_messages(bag, topics=['hand_pose']))) == held   # no --allow-partial
    assert next(bag.glob('*.unrepaired'))
