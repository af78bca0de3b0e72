"""config/push_wrench.yaml end to end: simulator dataset bags (wrist F/T sensor, impedance
equilibrium pose) -> trainer (CLI process) -> estimator (process) fed one of the bags over DDS,
giving the posteriors of the offline filter."""
import json
import re
import subprocess

import numpy as np
import pytest

from ros_helpers import PY, REPO, ros_env, start, stop
from star_ros.assembler import trajectories_from_bag, trajectories_from_bags

pytestmark = [pytest.mark.dds, pytest.mark.slow]
SPEC = REPO / 'config' / 'push_wrench.yaml'
# bag topics the estimator does not subscribe to (the replay does not wait for them)
UNWATCHED = 'true_phase,clock,joint_states,desired_joint_states,finger_torques,command'


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp('push_wrench')
    sim = subprocess.run([PY, '-m', 'star_ros.nodes.sim', '--dataset', str(d / 'bags'),
                          '--task', 'push', '--episodes', '8', '--seed', '0'],
                         capture_output=True, text=True, timeout=300)
    assert sim.returncode == 0, sim.stderr
    bags = sorted((d / 'bags').glob('push_*'))
    assert len(bags) == 8
    model = d / 'push_wrench.npz'
    train = subprocess.run([PY, '-m', 'star_ros.nodes.trainer', *map(str, bags[:6]), '--task',
                            str(SPEC), '--out', str(model), '--restarts', '4', '--seed', '0'],
                           capture_output=True, text=True, timeout=300)
    assert train.returncode == 0, train.stderr
    return {'dir': d, 'bags': bags, 'model': model, 'train': train}


def test_setpoint_actions_are_the_commands(dataset):
    """The equilibrium pose moves by exactly the exploration policy's command each step."""
    for bag in dataset['bags'][:2]:
        (ew,) = trajectories_from_bag(bag, SPEC)
        (ec,) = trajectories_from_bag(bag, 'push')
        np.testing.assert_allclose(ew.actions, ec.actions, atol=1e-9)
        np.testing.assert_array_equal(ew.labels, ec.labels)
        assert ew.states[:, 2].max() > 5.0          # the push force (N) once in contact


def test_trained_on_the_wrist_wrench(dataset):
    out = dataset['train'].stdout
    acc = float(re.search(r'segmentation accuracy vs labels .*: one-to-one ([\d.]+)%',
                          out).group(1))
    assert acc > 85.0, out


def test_estimator_on_a_bag_equals_the_offline_filter(dataset, tmp_path):
    from star_ros.model import load_model
    model = load_model(dataset['model'])
    bags = dataset['bags'][6:]
    episodes = trajectories_from_bags(bags, model.metadata_['task_spec'])
    ref = np.concatenate([np.asarray(model.filter((e.states, e.actions))) for e in episodes])
    env = ros_env(tmp_path)
    est = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args',
                 '-p', f'model_file:={dataset["model"]}', '-p', 'input_reliability:=reliable'],
                env)
    out = tmp_path / 'feed.json'
    try:
        args = [PY, str(REPO / 'test' / 'ros_tool.py'), '--out', str(out), '--outputs', 'phase',
                '--rate', '40', '--expect', str(len(ref) + len(episodes)), '--quiet', '2.0',
                '--timeout', '60', '--unwatched', UNWATCHED]
        for b in bags:
            args += ['--bag', str(b)]
        feed = subprocess.run(args, env=env, capture_output=True, text=True, timeout=90)
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert feed.returncode == 0, feed.stderr
    assert alive and rc == 0, err
    got = np.array([m['posterior'] for m in json.loads(out.read_text())['outputs']['phase']
                    if m['step'] > 0])
    # Actions from set-points: step t is complete when the set-point of t+1 arrives, so live
    # the last step of the last episode waits for a message that never comes; the estimator
    # releases it once the inputs have been quiet for episode_gap, and its posterior (which
    # does not need the missing action) is the offline one too.
    assert got.shape == (len(ref), 3), (got.shape, ref.shape, err[-2000:])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


# Collects the estimator's posteriors on `phase` (PhaseEstimate; step 0 of an episode carries
# none), prints them as JSON.
LISTEN = r'''
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from star_ros.nodes.runtime import import_msg
want, timeout = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node('phase_listener')
end = time.monotonic() + timeout
types = {}
while time.monotonic() < end and '/phase' not in types:
    rclpy.spin_once(node, timeout_sec=0.1)
    types = dict(node.get_topic_names_and_types())
got = []
def cb(m):
    if m.step > 0:
        got.append(list(m.posterior))
sub = node.create_subscription(import_msg(types['/phase'][0]), 'phase', cb,
                               QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
while time.monotonic() < end and sub.get_publisher_count() < 1:   # matched here, not just listed
    rclpy.spin_once(node, timeout_sec=0.05)
print('ready', flush=True)
while time.monotonic() < end and len(got) < want:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(got), flush=True)
rclpy.try_shutdown()
'''


def test_live_sim_to_estimator_equals_the_offline_filter(dataset, tmp_path):
    """The sim node live (episode 0 of seed 0 again, now over DDS) -> the estimator: the
    posteriors of the offline filter on the dataset bag of the same episode."""
    from star_ros.model import load_model
    model = load_model(dataset['model'])
    (ep,) = trajectories_from_bag(dataset['bags'][0], SPEC)
    ref = np.asarray(model.filter((ep.states, ep.actions)))
    env = ros_env(tmp_path)
    est = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args',
                 '-p', f'model_file:={dataset["model"]}', '-p', 'input_reliability:=reliable'],
                env)
    listener = start([PY, '-c', LISTEN, str(len(ref)), '90'], env)
    sim = None
    try:
        assert listener.stdout.readline().strip() == 'ready', listener.stderr.read()
        sim = start([PY, '-m', 'star_ros.nodes.sim', '--ros-args', '-p', 'task:=push',
                     '-p', 'seed:=0', '-p', 'episodes:=1', '-p', 'real_time_factor:=0',
                     '-p', 'wait_for_subscribers:=1', '-p',
                     'wait_topics:=[hand_pose,wrench,marker_pose,desired_hand_pose]'], env)
        out, err_l = listener.communicate(timeout=120)
        rc_sim, _, err_sim = stop(sim, timeout=60) if sim.poll() is None else (
            sim.returncode, *sim.communicate())
    finally:
        for proc in (listener, sim):
            if proc is not None and proc.poll() is None:
                stop(proc)
        rc, _, err = stop(est)
    assert rc == 0, err
    assert rc_sim == 0, err_sim[-2000:]
    got = np.array(json.loads(out.strip().splitlines()[-1]))
    # the last step waits for a set-point that never comes (the sim stopped) until the
    # inputs have been quiet for episode_gap; then its posterior is published as well
    assert got.shape == (len(ref), 3), (got.shape, ref.shape, err[-2000:])
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
