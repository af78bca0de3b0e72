"""Serialized JointState messages read in place (star_ros/assembler/cdr.py) give exactly what
the full deserialization gives: the same values, the same skip reasons and details, the
same steps and counters; other encodings and types are deserialized (the fallback)."""
import math
import random

import numpy as np
import pytest

from star_ros.assembler import Assembler
from star_ros.assembler.readers import Skip, TopicReader
from star_ros.taskspec import load_task_spec

rclpy_serialization = pytest.importorskip('rclpy.serialization')
from sensor_msgs.msg import JointState  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402

serialize, deserialize = rclpy_serialization.serialize_message, \
    rclpy_serialization.deserialize_message
S = 1_000_000_000
JS = 'sensor_msgs/msg/JointState'

SPEC = {
    'task': 'cdr', 'version': 1,
    'step': {'trigger': 'joints', 'tolerance': 0.02, 'episode_gap': 0.5},
    'topics': {'joints': {'type': JS}, 'cmd': {'type': JS},
               'hand': {'type': 'geometry_msgs/msg/PoseStamped'}},
    'projections': {'syn': {'a': 0.5, 'b': -0.25, 'joint_é': 2.0}},
    'state': [{'name': 'qa', 'topic': 'joints', 'field': 'position', 'joint': 'a'},
              {'name': 'vb', 'topic': 'joints', 'field': 'velocity', 'joint': 'b'},
              {'name': 'syn', 'topic': 'joints', 'field': 'position', 'projection': 'syn'},
              {'name': 'hx', 'topic': 'hand', 'field': 'position.x'}],
    'action': [{'name': 'ec', 'topic': 'cmd', 'field': 'effort', 'joint': 'c'}],
    'features': ['bias'],
}
POOL = ['a', 'b', 'c', 'joint_é', 'd', 'a_much_longer_joint_name_17', 'x']


def random_joint_state(rng: random.Random, names=None) -> JointState:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = rng.randrange(1 << 31), rng.randrange(S)
    m.header.frame_id = 'f' * rng.randrange(10)
    if names is None:
        names = rng.sample(POOL, rng.randrange(len(POOL) + 1))
        if names and rng.random() < 0.05:
            names.append(names[0])                          # repeated name
    m.name = names
    for f in ('position', 'velocity', 'effort'):
        n = len(names) if rng.random() < 0.85 else rng.randrange(8)
        vals = [rng.gauss(0, 10) for _ in range(n)]
        if vals and rng.random() < 0.05:
            vals[rng.randrange(n)] = rng.choice([math.nan, math.inf, -math.inf])
        setattr(m, f, vals)
    return m


def outcome(reader, msg):
    try:
        return 'ok', reader.values(msg)
    except Skip as skip:
        return 'skip', skip.reason, skip.detail


def readers(topic):
    spec = load_task_spec(SPEC)
    chans = [c for c in (*spec.state, *spec.action) if c.topic == topic]
    make = lambda: TopicReader(topic, JS, chans, spec.projections,  # noqa: E731
                               lambda raw: deserialize(raw, JointState))
    return make(), make()


@pytest.mark.parametrize('topic', ['joints', 'cmd'])
def test_in_place_values_equal_the_deserialized_message(topic):
    """Many messages (names changing or repeating, empty and odd-length frame ids and arrays,
    wrong sizes, missing and repeated joints, NaN/inf): identical outcomes."""
    rng = random.Random(11)
    by_object, in_place = readers(topic)
    assert in_place.reads_raw
    seen = set()
    names = None
    for i in range(3000):
        if i % 10 == 0:                     # a live topic repeats its names: new ones now and then
            names = random_joint_state(rng).name
        msg = random_joint_state(rng, list(names) if rng.random() < 0.9 else None)
        raw = bytes(serialize(msg))
        want = outcome(by_object, deserialize(raw, JointState))
        got = outcome(in_place, raw)
        assert got == want, (i, msg)
        seen.add(want[1] if want[0] == 'skip' else 'ok')
    assert in_place.missing_joints == by_object.missing_joints
    # every branch was taken
    assert {'ok', 'wrong_size', 'missing_joint', 'non_finite'} <= seen, seen


def test_rosbags_serialized_bytes_and_big_endian_fallback():
    """Bytes from another serializer (rosbags) read the same; big-endian CDR is not read in
    place but deserialized, with the same values; without a deserializer it is counted."""
    from star_ros.bags import typestore
    from test_sensor_types import _to_rosbags
    ts = typestore()
    rng = random.Random(5)
    by_object, in_place = readers('joints')
    for _ in range(200):
        msg = random_joint_state(rng, ['c', 'b', 'joint_é', 'a'])
        bag_msg = _to_rosbags(ts, JS, msg)
        want = outcome(by_object, msg)
        for le in (True, False):
            raw = bytes(ts.serialize_cdr(bag_msg, JS, little_endian=le))
            assert raw[:2] == (b'\x00\x01' if le else b'\x00\x00')
            assert outcome(in_place, raw) == want
    spec = load_task_spec(SPEC)
    chans = [c for c in spec.state if c.topic == 'joints']
    no_fallback = TopicReader('joints', JS, chans, spec.projections)
    big = bytes(ts.serialize_cdr(bag_msg, JS, little_endian=False))
    assert not no_fallback.reads_in_place(big)
    with pytest.raises(Skip) as info:
        no_fallback.deserialized(big)
    assert info.value.reason == 'bad_message'
    asm = Assembler(SPEC)           # no deserializer: counted, not raised
    assert asm.push('joints', 0, big) == []
    assert asm.skipped_by_topic[('joints', 'bad_message')] == 1


def _stream(rng: random.Random, n=400):
    """(topic, ns, rclpy message) at 100 Hz: joints (trigger), cmd, hand; a few bad ones."""
    out = []
    t = 5 * S
    for k in range(n):
        t += S // 100 if k != 150 else S          # an episode gap
        if k == 300:
            t += 3 * S // 100                     # missed steps
        for topic in ('hand', 'cmd', 'joints'):
            if topic == 'hand':
                m = PoseStamped()
                m.pose.position.x = rng.gauss(0, 1)
            else:
                m = JointState()
                m.name = ['a', 'joint_é', 'b'] if topic == 'joints' else ['c']
                if k == 200 and topic == 'joints':
                    m.name = ['a', 'b']               # a joint goes missing
                m.position = [rng.gauss(0, 1) for _ in m.name]
                m.velocity = [rng.gauss(0, 1) for _ in m.name]
                m.effort = [rng.gauss(0, 1) for _ in m.name]
                if k == 50 and topic == 'cmd':
                    m.effort = []                     # wrong size
                if k == 60 and topic == 'joints':
                    m.position = [math.nan, 0.0, 0.0]
            st = t if k != 90 else 0                  # zero stamp
            if k == 120 and topic == 'joints':
                st = t + 40 * S                       # a stray stamp (waits aside, dropped)
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(st, S)
            out.append((topic, t, m))
        if k == 70:
            out.append(out[-1])                       # the same trigger twice: out of order
    return out


def _run(msgs, as_bytes):
    asm = Assembler(SPEC, deserialize=lambda topic, raw: deserialize(
        raw, PoseStamped if topic == 'hand' else JointState))
    steps = []
    for topic, ns, m in msgs:
        steps += asm.push(topic, ns, bytes(serialize(m)) if as_bytes else m)
    steps += asm.flush()
    return asm, steps


def test_assembler_on_serialized_messages_equals_the_objects():
    """The same stream, as messages and as CDR bytes (JointState read in place, PoseStamped
    deserialized): the same steps and the same counters."""
    msgs = _stream(random.Random(3))
    ref, want = _run(msgs, False)
    asm, got = _run(msgs, True)
    assert asm.raw_topics == {'joints', 'cmd'}
    assert len(got) == len(want) > 300
    for a, b in zip(got, want):
        assert (a.stamp_ns, a.new_episode, a.episode, a.index, a.action_known) == \
            (b.stamp_ns, b.new_episode, b.episode, b.index, b.action_known)
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.action, b.action)
    assert asm.stats() == ref.stats()
    assert asm.last_detail == ref.last_detail
    for reason in ('missing_joint', 'wrong_size', 'non_finite', 'zero_stamp', 'out_of_order',
                   'stamp_jump'):
        assert ref.skipped[reason] > 0, reason
    assert ref.missed_steps > 0


def test_undecodable_bytes_are_counted_not_raised():
    asm = Assembler(SPEC, deserialize=lambda topic, raw: deserialize(raw, JointState))
    good = JointState(name=['a', 'joint_é', 'b'], position=[1.0, 2.0, 3.0],
                      velocity=[1.0, 2.0, 3.0])
    good.header.stamp.sec = 7
    raw = bytes(serialize(good))
    assert asm.push('joints', 0, raw[:40]) == []          # truncated: neither way decodes
    assert asm.push('joints', 0, b'\x00\x01\x00') == []   # too short for a header
    assert asm.skipped['bad_message'] == 2
    assert asm.skipped_by_topic[('joints', 'bad_message')] == 2
    assert 'cannot deserialize' in asm.last_detail['bad_message']
