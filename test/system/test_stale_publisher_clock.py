"""Over real DDS: a second publisher on an input topic stamping with another clock
(wall time, while the bag is on sim time) costs no posterior; its messages are counted as
``skipped_stamp_jump:hand_pose`` and hinted in the estimator's diagnostics."""
import json
import subprocess
import time

import numpy as np
import pytest

from ros_helpers import PY, REPO, ros_env, start, stop
from star_ros.assembler import trajectories_from_bag

pytestmark = [pytest.mark.dds, pytest.mark.slow]

# publishes hand_pose stamped with the wall clock at 50 Hz until killed
STALE = r'''
import time
import rclpy
from geometry_msgs.msg import PoseStamped
rclpy.init()
node = rclpy.create_node('stale_tracker')
pub = node.create_publisher(PoseStamped, 'hand_pose', 100)
sent_matched = 0
while rclpy.ok():
    m = PoseStamped()
    now = time.time_ns()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(now, 10**9)
    m.pose.position.x = 123.0
    m.pose.orientation.w = 1.0
    pub.publish(m)
    if pub.get_subscription_count() > 0:
        sent_matched += 1
        if sent_matched == 20:        # the estimator has had 20 of them: the test may feed
            print('matched', flush=True)
    rclpy.spin_once(node, timeout_sec=0.02)
'''


def wait_for_line(proc, text: str, timeout: float) -> bool:
    """True once ``proc`` printed a line holding ``text`` (False after ``timeout`` s)."""
    import select
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready and text in proc.stdout.readline():
            return True
        if proc.poll() is not None:
            return False
    return False


def test_a_second_publisher_on_another_clock_costs_no_posterior(tiny_data, tmp_path):
    from star_ros.model import load_model
    model_file = tmp_path / 'tiny.npz'
    train = subprocess.run([PY, '-m', 'star_ros.nodes.trainer', str(tiny_data['bag']), '--task',
                            str(tiny_data['spec']), '--phases', '2', '--out', str(model_file),
                            '--seed', '3', '--restarts', '2', '--quiet'],
                           capture_output=True, text=True, timeout=120)
    assert train.returncode == 0, train.stderr
    model = load_model(model_file)
    episodes = trajectories_from_bag(tiny_data['bag'], tiny_data['spec'])
    ref = np.concatenate([np.asarray(model.filter((e.states, e.actions))) for e in episodes])
    env = ros_env(tmp_path)
    est = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
                 f'model_file:={model_file}', '-p', 'input_reliability:=reliable',
                 '-p', 'diagnostics_period:=0.5'], env)
    stale = start([PY, '-c', STALE], env)
    out = tmp_path / 'feed.json'
    try:
        # the second publisher must be matched to the estimator before the bag is fed,
        # or (on a loaded machine) its messages may come only after the feed has ended
        assert wait_for_line(stale, 'matched', 60), 'the second publisher never matched'
        feed = subprocess.run([PY, str(REPO / 'test' / 'ros_tool.py'), '--bag',
                               str(tiny_data['bag']), '--out', str(out), '--outputs',
                               'phase,diagnostics', '--rate', '40', '--expect', str(len(ref)),
                               '--quiet', '1.5', '--timeout', '60'],
                              env=env, capture_output=True, text=True, timeout=90)
        alive = est.poll() is None and stale.poll() is None
    finally:
        stop(stale)
        rc, _, err = stop(est)
    assert feed.returncode == 0, feed.stderr
    assert alive and rc == 0, err
    outs = json.loads(out.read_text())['outputs']
    got = np.array([m['posterior'] for m in outs['phase'] if m['step'] > 0])
    assert got.shape == ref.shape, (got.shape, ref.shape)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    values = outs['diagnostics'][-1]['status'][0]['values']
    assert int(values.get('skipped_stamp_jump:hand_pose', 0)) > 10, values
    assert 'hand_pose stamped negative or more than' in values['hints'], values['hints']
