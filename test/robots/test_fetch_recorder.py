"""The Fetch recorder (gymnasium-robotics on MuJoCo): bags with ROS conventions, labels beside
them that agree with the labels topic, and config/fetch_push.yaml reading them."""
import csv
import pathlib

import numpy as np
import pytest

pytest.importorskip('mujoco', reason='the robots extra (mujoco, gymnasium-robotics) is not installed')
pytest.importorskip('gymnasium_robotics', reason='the robots extra is not installed')

from star_ros.bags import bag_topics, read_messages  # noqa: E402

SPEC = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'fetch_push.yaml'


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    from star_ros.robots.fetch.bag import record_dataset
    out = tmp_path_factory.mktemp('fetch')
    bags = record_dataset(out, 2, seed=7)
    return out, bags


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_bags_have_the_topics_at_their_rates(dataset):
    out, bags = dataset
    topics = bag_topics(bags[0])
    assert topics['/cmd_vel'][0] == 'geometry_msgs/msg/TwistStamped'
    assert topics['/finger_wrench'][0] == 'geometry_msgs/msg/WrenchStamped'
    assert topics['/joint_states'][0] == 'sensor_msgs/msg/JointState'
    n_cmd, n_marker = topics['/cmd_vel'][1], topics['/mocap/block_pose'][1]
    assert 4.5 < n_marker / n_cmd < 5.5              # 125 Hz marker against 25 Hz commands
    cmd = [_stamp(m.msg) for m in read_messages(bags[0], ['/cmd_vel'])]
    assert set(np.diff(cmd)) == {40_000_000}
    marker = [_stamp(m.msg) for m in read_messages(bags[0], ['/mocap/block_pose'])]
    assert set(np.diff(marker)) == {8_000_000}


def test_side_file_labels_match_the_topic_and_the_physics(dataset):
    out, bags = dataset
    with open(out / 'labels.csv') as f:
        rows = list(csv.DictReader(f))
    assert set(rows[0]) == {'stamp_ns', 'phase'} and {r['phase'] for r in rows} == {'free', 'push'}
    by_stamp = {int(r['stamp_ns']): r['phase'] for r in rows}
    cmd = [_stamp(m.msg) for m in read_messages(bags[0], ['/cmd_vel'])]
    topic = [m.msg.data for m in read_messages(bags[0], ['/true_phase'])]
    assert len(topic) == len(cmd) - 1                 # the last command only closes a step
    assert [by_stamp[t] for t in cmd[:-1]] == [('free', 'push')[k] for k in topic]
    # a push step is one where the marker moved (more than 0.5 mm in 40 ms)
    pose = {_stamp(m.msg): m.msg.pose.position for m in read_messages(bags[0], ['/mocap/block_pose'])}
    stamps = np.array(sorted(pose))
    moved = []
    for t in cmd[:-1]:
        a = pose[stamps[np.argmin(abs(stamps - t))]]
        b = pose[stamps[np.argmin(abs(stamps - t - 40_000_000))]]
        moved.append(np.hypot(b.x - a.x, b.y - a.y))
    moved = np.array(moved)
    push = np.array(topic) == 1
    assert push.any() and (~push).any()
    assert np.median(moved[push]) > 1e-3 > np.median(moved[~push])


def test_the_task_spec_reads_every_step(dataset):
    from star_ros.assembler import trajectories_from_bags
    from star_ros.taskspec import load_task_spec
    out, bags = dataset
    spec = load_task_spec(SPEC)
    eps = trajectories_from_bags(bags, spec)
    with open(out / 'labels.csv') as f:
        n_labels = sum(1 for _ in f) - 1
    assert len(eps) == 2 and sum(e.T for e in eps) == n_labels
    assert spec.state_names[-2:] == ['force_x', 'force_y']
    force = np.concatenate([e.states[:-1, -2:] for e in eps])
    labels = np.concatenate([e.labels for e in eps])
    assert np.abs(force[labels == 0]).mean() < np.abs(force[labels == 1]).mean()
