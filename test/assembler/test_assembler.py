"""Assembler: messages -> steps, bags -> trajectories (synthetic messages and real bags)."""
import copy
import math
import random

import numpy as np
import pytest

from ros_helpers import (TINY_SPEC, TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag)
from star_ros.assembler import Assembler, assemble_messages, load_bag, trajectories_from_bag
from star_ros.bags import BagError

S = 1_000_000_000


@pytest.fixture(scope='module')
def eps():
    rng = np.random.default_rng(1)
    return [tiny_episode(rng, T=30) for _ in range(3)]


@pytest.mark.parametrize('kind', ['ns', 'rosbags', 'rclpy'])
def test_stream_to_episodes(eps, kind):
    episodes, asm = assemble_messages(tiny_stream(eps, Factory(kind)), TINY_SPEC)
    assert len(episodes) == 3
    for e, (s, a, lab) in zip(episodes, eps):
        np.testing.assert_allclose(e.states, s)
        np.testing.assert_allclose(e.actions, a)
        np.testing.assert_array_equal(e.labels, lab)
        assert e.stamps.shape == (len(s),) and np.all(np.diff(e.stamps) == S // 10)
    assert not asm.skipped and not asm.dropped_steps


def test_arrival_order_within_a_stamp_does_not_matter(eps):
    msgs = list(tiny_stream(eps, Factory('ns'), labels=False))
    rnd = random.Random(0)
    # swap sensor and trigger of the same stamp at random (DDS does not order across topics)
    for i in range(0, len(msgs) - 1, 2):
        if rnd.random() < 0.5:
            msgs[i], msgs[i + 1] = msgs[i + 1], msgs[i]
    ref, _ = assemble_messages(tiny_stream(eps, Factory('ns'), labels=False), TINY_SPEC)
    got, asm = assemble_messages(msgs, TINY_SPEC)
    assert [e.T for e in got] == [e.T for e in ref]
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)


def test_live_steps_come_out_without_waiting_for_the_next_trigger(eps):
    asm = Assembler(TINY_SPEC)
    out = []
    for topic, ns, msg in tiny_stream(eps[:1], Factory('ns'), labels=False):
        steps = asm.push(topic, ns, msg)
        if topic == 'command':
            assert len(steps) == 1 and steps[0].stamp_ns == ns   # sensors came first
        out += steps
    assert out[0].new_episode and not any(s.new_episode for s in out[1:])


def test_tolerance_and_closest_match():
    f = Factory('ns')
    asm = Assembler(TINY_SPEC)   # tolerance 20 ms
    t = 5 * S
    msgs = [('hand_pose', t - 15_000_000, f.pose(t - 15_000_000, x=1.0)),
            ('hand_pose', t + 5_000_000, f.pose(t + 5_000_000, x=2.0)),   # closest
            ('command', t, f.joints(t, ['u'], [0.5])),
            ('hand_pose', t + 100_000_000 - 30_000_000, f.pose(t + 70_000_000, x=3.0)),
            ('command', t + 100_000_000, f.joints(t + 100_000_000, ['u'], [0.5])),  # 30 ms: none
            ('hand_pose', t + 200_000_000, f.pose(t + 200_000_000, x=4.0)),
            ('command', t + 200_000_000, f.joints(t + 200_000_000, ['u'], [0.5]))]
    steps = [s for m in msgs for s in asm.push(*m)] + asm.flush()
    assert [s.state[0] for s in steps] == [2.0, 4.0]
    assert asm.dropped_steps == {'no_match:hand_pose': 1}
    assert steps[1].new_episode            # never a transition across a missing step
    assert [s.index for s in steps] == [0, 2]


def _bad_inputs():
    f = Factory('ns')
    t = [10 * S + k * S // 10 for k in range(12)]
    good = lambda k, x=None: ('hand_pose', t[k], f.pose(t[k], x=k if x is None else x))
    cmd = lambda k: ('command', t[k], f.joints(t[k], ['u'], [0.1]))
    msgs = []
    for k in range(12):
        if k == 2:
            msgs.append(('hand_pose', t[k], f.pose(t[k], x=float('nan'))))
        elif k == 4:
            msgs.append(('hand_pose', t[k], f.pose(t[k], q=(0, 0, 0, 0))))
        else:
            msgs.append(good(k))
        if k == 6:
            msgs.append(('command', t[k], f.joints(t[k], ['v'], [0.1])))           # missing joint
        elif k == 8:
            msgs.append(('command', t[k], f.joints(t[k], ['u'], [0.1, 0.2])))      # wrong size
        elif k == 9:
            msgs.append(('command', t[k], f.joints(t[k], ['u'], [float('inf')])))
        else:
            msgs.append(cmd(k))
        if k == 10:
            msgs.append(('hand_pose', t[k] - 5, f.pose(t[k] - 5, x=99)))            # out of order
            msgs.append(('hand_pose', 0, f.pose(0, x=99)))                          # zero stamp
            msgs.append(('hand_pose', t[k] + 1, object()))                          # wrong type
    return msgs


def test_malformed_messages_are_counted_and_skipped():
    msgs = _bad_inputs()
    asm = Assembler(TINY_SPEC)
    steps = [s for m in msgs for s in asm.push(*m)] + asm.flush()   # never raises
    assert dict(asm.skipped) == {'non_finite': 2, 'missing_joint': 1, 'wrong_size': 1,
                                 'out_of_order': 1, 'zero_stamp': 1, 'bad_message': 1}
    # bad_quaternion only applies to yaw fields; position.x of a zero quaternion is fine
    assert asm.dropped_steps == {'no_match:hand_pose': 1, 'bad_trigger:command': 3}
    assert [s.index for s in steps] == [0, 1, 3, 4, 5, 7, 10, 11]
    assert [s.new_episode for s in steps] == [True, False, True, False, False, True, True, False]
    assert all(np.all(np.isfinite(s.state)) for s in steps)
    episodes, _ = assemble_messages(msgs, TINY_SPEC)
    assert [e.T for e in episodes] == [1, 2, 1]      # segments; the single-step one dropped


def test_time_going_back_by_more_than_the_gap_restarts(eps):
    # a bag played twice under use_sim_time: the second pass is a new episode, not out of order
    msgs = list(tiny_stream(eps[:1], Factory('ns'))) * 2
    episodes, asm = assemble_messages(msgs, TINY_SPEC)
    assert [e.T for e in episodes] == [30, 30] and asm.resets == 1 and not asm.skipped
    np.testing.assert_array_equal(episodes[1].labels, eps[0][2])


def test_yaw_unwrap_and_quaternion_checks():
    spec = copy.deepcopy(TINY_SPEC)
    spec['state'] = [{'name': 'yaw', 'topic': 'hand_pose', 'field': 'yaw', 'unwrap': True},
                     {'name': 'raw', 'topic': 'hand_pose', 'field': 'yaw'}]
    spec['features'] = ['bias']
    f = Factory('rosbags')
    angles = np.linspace(0, 4 * math.pi, 41)        # two full turns
    msgs = []
    for k, a in enumerate(angles):
        t = S + k * S // 10
        msgs += [('hand_pose', t, f.pose(t, yaw=a)), ('command', t, f.joints(t, ['u'], [0.0]))]
    t = 20 * S                                      # new episode: unwrapping restarts
    msgs += [('hand_pose', t, f.pose(t, yaw=3.0)), ('command', t, f.joints(t, ['u'], [0.0])),
             ('hand_pose', t + S // 10, f.pose(t + S // 10, yaw=-3.0)),
             ('command', t + S // 10, f.joints(t + S // 10, ['u'], [0.0])),
             ('hand_pose', t + S // 5, f.pose(t + S // 5, q=(0, 0, 0, 0))),
             ('command', t + S // 5, f.joints(t + S // 5, ['u'], [0.0]))]
    episodes, asm = assemble_messages(msgs, spec)
    np.testing.assert_allclose(episodes[0].states[:, 0], angles, atol=1e-9)
    assert np.all(np.abs(episodes[0].states[:, 1]) <= math.pi + 1e-12)
    np.testing.assert_allclose(episodes[1].states[:, 0], [3.0, 2 * math.pi - 3.0])
    assert asm.skipped['bad_quaternion'] == 1


def test_projection_and_joint_order():
    spec = copy.deepcopy(TINY_SPEC)
    spec['topics']['joint_states'] = {'type': 'sensor_msgs/msg/JointState'}
    spec['projections'] = {'syn': {'a': 0.6, 'c': 0.8}}
    spec['state'] = [{'name': 's', 'topic': 'joint_states', 'field': 'position', 'projection': 'syn'},
                     {'name': 'tau', 'topic': 'joint_states', 'field': 'effort', 'joint': 'b'}]
    spec['features'] = ['s', 'bias']
    f = Factory('rclpy')
    msgs = []
    for k, names in enumerate([['a', 'b', 'c'], ['c', 'a', 'b', 'extra']]):
        t = S + k * S // 10
        pos = {'a': 1.0, 'b': 2.0, 'c': 3.0 + k, 'extra': 9.0}
        eff = {'a': 0.0, 'b': 5.0 + k, 'c': 0.0, 'extra': 0.0}
        msgs += [('joint_states', t, f.joints(t, names, [pos[n] for n in names], [],
                                              [eff[n] for n in names])),
                 ('command', t, f.joints(t, ['u'], [0.0]))]
    ep, asm = assemble_messages(msgs, spec)
    np.testing.assert_allclose(ep[0].states, [[0.6 + 2.4, 5.0], [0.6 + 3.2, 6.0]])
    assert not asm.skipped     # velocity is empty but not used


def test_period_mode():
    spec = copy.deepcopy(TINY_SPEC)
    spec['step'] = {'period': 0.1, 'tolerance': 0.02, 'episode_gap': 0.5}
    f = Factory('ns')
    msgs = []
    for k in range(30):                         # 100 Hz sensor, 50 Hz command, starting off-grid
        t = S + 3_000_000 + k * 10_000_000
        msgs.append(('hand_pose', t, f.pose(t, x=k)))
        if k % 2 == 0:
            msgs.append(('command', t, f.joints(t, ['u'], [k])))
    steps = []
    asm = Assembler(spec)
    for m in msgs:
        steps += asm.push(*m)
    steps += asm.flush()
    assert [s.stamp_ns for s in steps] == [S + 100_000_000, S + 200_000_000]
    assert [s.state[0] for s in steps] == [10, 20]
    assert [s.action[0] for s in steps] == [10, 20]


# -- bags ----------------------------------------------------------------------------------

@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_bag_round_trip(tmp_path, eps, storage):
    bag = write_bag(tmp_path / 'b', tiny_stream(eps, Factory('rosbags')), TINY_TYPES, storage)
    res = load_bag(bag, TINY_SPEC)
    assert len(res.episodes) == 3
    for e, (s, a, lab) in zip(res.episodes, eps):
        np.testing.assert_allclose(e.states, s)
        np.testing.assert_array_equal(e.labels, lab)
    assert res.episodes[1].source.endswith('#1')


def test_labels_tied_in_log_time_with_the_episode_start(tmp_path, eps):
    # the label of transition 0 logged at the same time as (and before) the episode's first step
    out = list(tiny_stream(eps, Factory('ns')))
    reordered = []
    i = 0
    while i < len(out):
        if i + 2 < len(out) and out[i + 2][0] == 'true_phase' and out[i][1] == out[i + 2][1]:
            reordered += [out[i + 2], out[i], out[i + 1]]      # label first at equal log time
            i += 3
        else:
            reordered.append(out[i])
            i += 1
    episodes, _ = assemble_messages(reordered, TINY_SPEC)
    for e, (_, _, lab) in zip(episodes, eps):
        np.testing.assert_array_equal(e.labels, lab)


def test_bag_errors_list_what_the_bag_contains(tmp_path, eps):
    bag = write_bag(tmp_path / 'b', ((t, ns, m) for t, ns, m in tiny_stream(eps, Factory('rosbags'))
                                     if t != 'hand_pose'),
                    {'command': TINY_TYPES['command'], 'true_phase': TINY_TYPES['true_phase']})
    with pytest.raises(BagError, match=r'missing topic hand_pose .*the bag contains /command '
                                       r'\[sensor_msgs/msg/JointState, 93 msgs\]'):
        trajectories_from_bag(bag, TINY_SPEC)
    spec = copy.deepcopy(TINY_SPEC)
    spec['topics']['hand_pose']['type'] = 'sensor_msgs/msg/JointState'
    spec['state'] = [{'name': 'x', 'topic': 'hand_pose', 'field': 'position', 'joint': 'x'}]
    spec['features'] = ['bias']
    good = write_bag(tmp_path / 'g', tiny_stream(eps, Factory('rosbags')), TINY_TYPES)
    with pytest.raises(BagError, match='topic hand_pose has type geometry_msgs/msg/PoseStamped, '
                                       'expected sensor_msgs/msg/JointState'):
        trajectories_from_bag(good, spec)
    with pytest.raises(BagError, match='no such bag'):
        trajectories_from_bag(tmp_path / 'none', TINY_SPEC)


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_truncated_bag(tmp_path, eps, storage):
    bag = write_bag(tmp_path / 'b', tiny_stream(eps, Factory('rosbags')), TINY_TYPES, storage)
    data = next(p for p in bag.iterdir() if p.name != 'metadata.yaml')
    raw = data.read_bytes()
    data.write_bytes(raw[:len(raw) // 2])
    with pytest.raises(BagError, match=r'damaged|truncated|not a readable') as exc:
        trajectories_from_bag(bag, TINY_SPEC)
    assert str(bag) in str(exc.value)


def test_bag_without_complete_steps(tmp_path, eps):
    f = Factory('rosbags')
    # hand_pose stamped on another clock: nothing within tolerance
    stream = [(t, ns, f.pose(ns + 50_000_000, x=1.0) if t == 'hand_pose' else m)
              for t, ns, m in tiny_stream(eps, f)]
    bag = write_bag(tmp_path / 'b', stream, TINY_TYPES)
    with pytest.raises(BagError, match=r'no trajectory.*no_match:hand_pose.*within 0.02 s'):
        trajectories_from_bag(bag, TINY_SPEC)


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_split_bag(tmp_path, eps, storage):
    """A bag split into two storage files (as `ros2 bag record --max-bag-size` writes)."""
    import shutil
    import yaml
    f = Factory('rosbags')
    first = write_bag(tmp_path / 'split', tiny_stream(eps[:2], f), TINY_TYPES, storage)
    t1 = 100 * S
    second = write_bag(tmp_path / 'part2', tiny_stream(eps[2:], f, t0_ns=t1), TINY_TYPES, storage)
    ext = 'db3' if storage == 'sqlite3' else 'mcap'
    shutil.move(second / f'part2.{ext}', first / f'split_1.{ext}')
    meta_path = first / 'metadata.yaml'
    a = yaml.safe_load(meta_path.read_text())
    b = yaml.safe_load((second / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    info = a['rosbag2_bagfile_information']
    part = b['files'][0]
    part['path'] = f'split_1.{ext}'
    info['files'].append(part)
    info['relative_file_paths'].append(f'split_1.{ext}')
    info['message_count'] += b['message_count']
    end = part['starting_time']['nanoseconds_since_epoch'] + part['duration']['nanoseconds']
    info['duration']['nanoseconds'] = end - info['starting_time']['nanoseconds_since_epoch']
    counts = {t['topic_metadata']['name']: t['message_count'] for t in b['topics_with_message_count']}
    for t in info['topics_with_message_count']:
        t['message_count'] += counts[t['topic_metadata']['name']]
    meta_path.write_text(yaml.safe_dump(a))
    episodes = trajectories_from_bag(first, TINY_SPEC)
    assert len(episodes) == 3
    for e, (s, a_, lab) in zip(episodes, eps):
        np.testing.assert_allclose(e.states, s)
        np.testing.assert_array_equal(e.labels, lab)
