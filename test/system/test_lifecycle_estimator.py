"""The managed estimator (`lifecycle_estimator`) driven through its lifecycle services from
another process: configure loads (a bad model fails the transition), activate opens the topics,
deactivate closes them, cleanup unloads."""
import json
import subprocess

import numpy as np
import pytest

from ros_helpers import PY, REPO, ros_env, start, stop
from star_ros.assembler import trajectories_from_bag
from test_estimator_node import feed, offline_rows, posteriors

pytestmark = [pytest.mark.dds, pytest.mark.slow]


def drive(env, ops):
    p = subprocess.run([PY, str(REPO / 'test' / 'lifecycle_driver.py'), '/estimator',
                        json.dumps(ops)], env=env, capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_lifecycle_transitions(tiny_model, tiny_data, tmp_path):
    from star_ros.model import load_model
    env = ros_env(tmp_path)
    node = start([PY, '-m', 'star_ros.nodes.estimator.lifecycle', '--ros-args',
                  '-p', f'model_file:={tmp_path / "missing.npz"}',
                  '-p', 'input_reliability:=reliable', '-p', 'input_qos_depth:=2000',
                  '-p', 'diagnostics_period:=0.2'], env)
    try:
        first = drive(env, [['get'], ['configure'], ['get'],
                            ['set', 'model_file', str(tiny_model)],
                            ['configure'], ['get'],
                            ['count', 'pub', '/phase', 0], ['count', 'sub', '/hand_pose', 0],
                            ['activate'], ['get'],
                            ['count', 'pub', '/phase', 1], ['count', 'pub', '/diagnostics', 1],
                            ['count', 'sub', '/hand_pose', 1], ['count', 'sub', '/command', 1]])
        outs = feed(tmp_path, env, [tiny_data['bag']], outputs='phase,diagnostics')
        second = drive(env, [['deactivate'], ['get'], ['count', 'pub', '/phase', 0],
                             ['count', 'sub', '/hand_pose', 0], ['cleanup'], ['get'],
                             ['configure'], ['activate'], ['get']])
        alive = node.poll() is None
    finally:
        rc, _, err = stop(node)
    assert alive and rc == 0, err
    assert first[:3] == [['get', 'unconfigured'], ['configure', False], ['get', 'unconfigured']]
    assert 'configure failed: model file' in err and 'missing.npz: no such file' in err
    assert first[3] == ['set', True, '']
    assert first[4:6] == [['configure', True], ['get', 'inactive']]
    assert [c[3] for c in first[6:8]] == [0, 0]            # nothing open while inactive
    assert first[8:10] == [['activate', True], ['get', 'active']]
    assert [c[3] for c in first[10:]] == [1, 1, 1, 1]
    episodes = trajectories_from_bag(tiny_data['bag'], str(tiny_data['spec']))
    np.testing.assert_allclose(posteriors(outs), offline_rows(load_model(tiny_model), episodes),
                               rtol=1e-9, atol=1e-12)
    levels = [(d['status'][0]['level'], d['status'][0]['message']) for d in outs['diagnostics']]
    assert any(lv == 0 and msg.endswith('steps/s') for lv, msg in levels), levels
    # the feed ends 1.5 s before the last status: > 3 periods without a step is a WARN
    assert levels[-1][0] == 1 and levels[-1][1].startswith('no model step for'), levels
    assert second[:2] == [['deactivate', True], ['get', 'inactive']]
    assert [c[3] for c in second[2:4]] == [0, 0]            # closed again
    assert second[4:] == [['cleanup', True], ['get', 'unconfigured'], ['configure', True],
                          ['activate', True], ['get', 'active']]


PROBE = """
import time, rclpy
rclpy.init()
n = rclpy.create_node('probe')
end = time.monotonic() + 20
names = []
while time.monotonic() < end and '/estimator/reset' not in names:
    rclpy.spin_once(n, timeout_sec=0.1)
    names = [s for s, _ in n.get_service_names_and_types()]
print(sorted(names))
"""


def test_plain_estimator_has_no_lifecycle(tiny_model, tmp_path):
    """The plain node (the default) is active from the start and offers no lifecycle."""
    env = ros_env(tmp_path)
    node = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args',
                  '-p', f'model_file:={tiny_model}'], env)
    try:
        got = drive(env, [['count', 'pub', '/phase', 1]])
        # services of one node are discovered together: once ~/reset shows, a lifecycle
        # service would show too
        probe = subprocess.run([PY, '-c', PROBE], env=env, capture_output=True, text=True,
                               timeout=40)
    finally:
        rc, _, err = stop(node)
    assert rc == 0, err
    assert got == [['count', 'pub', '/phase', 1]]
    assert '/estimator/reset' in probe.stdout and '/estimator/change_state' not in probe.stdout
