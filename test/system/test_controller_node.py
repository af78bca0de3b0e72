"""The controller node in the loop with the sim node (controller:=external) over real DDS.

A STAR model is trained from simulator bags as the demo pipeline does; the controller gets its
goal on the ``goal`` topic, the simulator runs one held-out episode driven by the controller's
``command``s.  The DDS episode must be the headless closed loop of star_ros.control (same
states through the same assembler, same seeded planner: the same actions), the box must end
near the goal, plans must be well-formed, and no command may have timed out.
"""
import json
import re
import time

import numpy as np
import pytest

from ros_helpers import PY, ros_env, start, stop, wait_for

pytestmark = [pytest.mark.dds, pytest.mark.slow]

SEED, STEPS, OFFSET = 4321, 25, 0.08


@pytest.fixture(scope='module')
def push_model(tmp_path_factory):
    from control_fixtures import train_models
    return train_models(tmp_path_factory.mktemp('ctl_model'), 'push', n_train=6)


def headless(model_path, goal):
    from star_ros.control import PhaseController, load_control_spec
    from star_ros.control.closed_loop import run_episode
    from star_ros.model import load_model
    from star_ros.taskspec import load_task_spec
    model = load_model(model_path)
    spec = load_task_spec(model.metadata_['task_spec'])
    cs = load_control_spec(spec, phase_names=model.phase_names)
    ctl = PhaseController(model.params_, cs, seed=0)
    return run_episode('push', spec, cs, SEED, 0, [goal], ctl, max_steps=STEPS), cs


def test_controller_drives_the_sim_over_dds(push_model, tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from diagnostic_msgs.msg import DiagnosticArray
    from star_ros.msg import PhasePlan
    from star_ros.nodes.runtime import input_qos, output_qos
    from star_ros.sim.dataset import episode_rng, get_task

    info = get_task('push').reset(episode_rng(SEED, 0))
    goal = info['box_start'][0] + OFFSET
    ref, cs = headless(push_model['star'], goal)
    env = ros_env(tmp_path)
    ctl = start([PY, '-m', 'star_ros.nodes.controller', '--ros-args', '-p',
                 f'model_file:={push_model["star"]}', '-p', 'diagnostics_period:=0.2',
                 '-p', 'input_reliability:=reliable'], env)
    rclpy.init(args=['--ros-args', '-r', '__node:=control_test'])
    node = rclpy.create_node('control_test')
    got = {'command': [], 'plan': [], 'marker_pose': [], 'diag': []}
    q = input_qos(200, 'reliable')
    node.create_subscription(JointState, 'command', lambda m: got['command'].append(m), q)
    node.create_subscription(PhasePlan, 'plan', lambda m: got['plan'].append(m), q)
    node.create_subscription(PoseStamped, 'marker_pose', lambda m: got['marker_pose'].append(m), q)
    node.create_subscription(DiagnosticArray, 'diagnostics', lambda m: got['diag'].append(m), q)
    pub = node.create_publisher(PoseStamped, 'goal', output_qos(5))
    spin = lambda: rclpy.spin_once(node, timeout_sec=0.02)  # noqa: E731

    def counter(key):
        return max([int(kv.value) for d in got['diag'] for kv in d.status[0].values
                    if kv.key == key] or [0])

    def goal_accepted():
        # a NaN goal is counted and refused (the goal stays unset), then the real one
        spin()
        msg = PoseStamped()
        msg.header.frame_id = 'world'
        msg.pose.position.x = float('nan') if counter('bad_goals') == 0 else goal
        pub.publish(msg)
        return counter('goals') > 0
    sim = None
    try:
        assert wait_for(goal_accepted, timeout=30, interval=0.05), ctl.stderr
        sim = start([PY, '-m', 'star_ros.nodes.sim', '--ros-args', '-p', 'task:=push',
                     '-p', 'controller:=external', '-p', 'real_time_factor:=0',
                     '-p', f'seed:={SEED}', '-p', 'episodes:=1', '-p', f'max_steps:={STEPS}',
                     '-p', 'wait_for_subscribers:=2', '-p', 'command_timeout:=10.0'], env)
        end = time.monotonic() + 120
        while sim.poll() is None and time.monotonic() < end:
            spin()
        for _ in range(50):
            spin()
        sim_rc, _, sim_err = stop(sim)
    finally:
        rc, _, ctl_err = stop(ctl)
        node.destroy_node()
        rclpy.shutdown()
    assert sim_rc == 0, sim_err
    assert counter('bad_goals') >= 1 and counter('held_no_goal') == 0
    assert rc == 0, ctl_err
    done = re.search(r'done: (\{.*\})', sim_err)
    stats = json.loads(done.group(1).replace("'", '"'))
    assert stats['steps'] == STEPS and stats['command_timeouts'] == 0, stats
    # one command per state, stamped with that state's stamp, within the bounds
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got['marker_pose']]
    cmds = got['command']
    assert len(cmds) == STEPS + 1
    assert [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in cmds] == stamps
    actions = np.array([c.position for c in cmds])
    assert list(cmds[0].name) == ['push_dx', 'push_dy']
    assert np.all(np.isfinite(actions))
    assert np.all(actions >= cs.action_lo - 1e-12) and np.all(actions <= cs.action_hi + 1e-12)
    # the DDS loop is the headless closed loop: same states, same seeded planner
    np.testing.assert_allclose(actions[:STEPS], ref.actions, rtol=0, atol=1e-9)
    final_box = got['marker_pose'][-1].pose.position.x
    assert abs(final_box - goal) < 0.03, (final_box, goal)
    # plans: horizon x sizes, phase rows are distributions, the first action is the command
    plan = got['plan'][5]
    H = plan.horizon
    assert len(plan.actions) == 2 * H and len(plan.state_means) == 6 * H
    P = np.array(plan.phase_probabilities).reshape(H, 3)
    np.testing.assert_allclose(P.sum(1), 1.0, atol=1e-9)
    assert list(plan.phase_names) == ['free', 'stiction', 'sliding']
    assert np.allclose(plan.actions[:2], actions[5])


def test_launch_file_starts_the_controller_with_its_parameters(tmp_path):
    launch_ros = pytest.importorskip('launch_ros', reason='launch_ros is not installed (CI)')
    import importlib.util
    from launch import LaunchContext
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from ros_helpers import REPO
    spec = importlib.util.spec_from_file_location('controller_launch',
                                                  REPO / 'launch' / 'controller.launch.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ld = mod.generate_launch_description()
    args = {a.name: a for a in ld.entities if isinstance(a, DeclareLaunchArgument)}
    assert set(args) == {'model_file', 'params_file', 'goal', 'namespace', 'use_sim_time',
                         'respawn', 'respawn_delay'}
    assert all(a.description for a in args.values())
    assert args['use_sim_time'].default_value[0].text == 'false'
    assert args['params_file'].default_value[0].text.endswith('config/controller.yaml')
    ctx = LaunchContext()
    ctx.launch_configurations.update(model_file='m.npz', goal='[0.72]')
    for a in args.values():
        a.visit(ctx)
    opaque = next(a for a in ld.entities if isinstance(a, OpaqueFunction))
    node, _stderr_watch = opaque.execute(ctx)
    assert isinstance(node, launch_ros.actions.Node)
    assert node.node_executable == 'controller' and node.node_package == 'star_ros'
    assert mod.controller_overrides('m.npz', 'true', '[0.72]') == {
        'model_file': 'm.npz', 'use_sim_time': True, 'goal': [0.72]}
    assert mod.controller_overrides('m.npz', 'False', '') == {'model_file': 'm.npz',
                                                               'use_sim_time': False}
    assert mod.controller_overrides('m.npz', 'True', '')['use_sim_time'] is True


def test_parameter_table_matches_the_config_file():
    import subprocess
    from ros_helpers import REPO
    p = subprocess.run([PY, '-m', 'star_ros.nodes.controller', '--write-config'],
                       capture_output=True, text=True, cwd=REPO, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout == (REPO / 'config' / 'controller.yaml').read_text()


@pytest.mark.parametrize('param, message', [
    ('model_file:=/nonexistent/m.npz', 'model file /nonexistent/m.npz: no such file'),
    ('control_spec:={bad}', 'no top-level control: section'),
    ('goal:=[1.0,2.0]', 'goal must be 1 finite values'),
])
def test_startup_errors_are_one_line(push_model, tmp_path, param, message):
    bad = tmp_path / 'bad_control.yaml'
    bad.write_text('weights: {box_x: 1.0}\n')
    args = [PY, '-m', 'star_ros.nodes.controller', '--ros-args',
            '-p', f'model_file:={push_model["star"]}', '-p', param.replace('{bad}', str(bad))]
    proc = start(args, ros_env(tmp_path))
    _, err = proc.communicate(timeout=60)
    rc = proc.returncode
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith('controller: error: ') and message in lines[0], err


def test_malformed_states_are_counted_and_no_nan_is_published(push_model, tmp_path):
    """States published by the test itself: a NaN box pose is skipped and counted, its step
    dropped (no command), every other step answered with a finite command."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from star_ros.nodes.runtime import input_qos, output_qos
    env = ros_env(tmp_path)
    ctl = start([PY, '-m', 'star_ros.nodes.controller', '--ros-args', '-p',
                 f'model_file:={push_model["star"]}', '-p', 'goal:=[0.7]', '-p', 'horizon:=5',
                 '-p', 'samples:=32', '-p', 'diagnostics_period:=0.2',
                 '-p', 'input_reliability:=reliable'], env)
    rclpy.init()
    node = rclpy.create_node('control_bad_input_test')
    cmds, diags = [], []
    cmd_sub = node.create_subscription(JointState, 'command', cmds.append,
                                       input_qos(50, 'reliable'))
    node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, input_qos(50, 'reliable'))
    pubs = {t: node.create_publisher(PoseStamped, t, output_qos(50))
            for t in ('hand_pose', 'desired_hand_pose', 'marker_pose')}
    spin = lambda: rclpy.spin_once(node, timeout_sec=0.02)  # noqa: E731

    def matched():
        spin()
        return all(p.get_subscription_count() > 0 for p in pubs.values()) and \
            cmd_sub.get_publisher_count() > 0
    try:
        assert wait_for(matched, timeout=30), ctl.stderr
        for k in range(6):
            stamp = 10**9 + k * 10**8
            for topic, x in (('hand_pose', 0.40), ('desired_hand_pose', 0.415),
                             ('marker_pose', float('nan') if k == 3 else 0.55)):
                msg = PoseStamped()
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
                msg.header.frame_id = 'world'
                msg.pose.position.x, msg.pose.position.y = x + 0.001 * k, -0.42
                msg.pose.orientation.w = 1.0
                pubs[topic].publish(msg)
            want = k + 1 if k < 3 else k      # step 3 waits, then is dropped at step 4
            assert wait_for(lambda: spin() or len(cmds) >= want, timeout=20), (k, len(cmds))
        # a status published after the last step: diagnostics come on their own period, so
        # an earlier one may hold the NaN's count but not yet the dropped step
        def settled():
            spin()
            if not diags:
                return False
            v = {kv.key: kv.value for kv in diags[-1].status[0].values}
            return v.get('steps') == '5' and 'dropped_step_no_match:marker_pose' in v
        assert wait_for(settled, timeout=10)
    finally:
        rc, _, err = stop(ctl)
        node.destroy_node()
        rclpy.shutdown()
    assert rc == 0, err
    stamps = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in cmds]
    assert stamps == [10**9 + k * 10**8 for k in (0, 1, 2, 4, 5)]
    assert all(np.all(np.isfinite(c.position)) for c in cmds)
    values = {kv.key: kv.value for kv in diags[-1].status[0].values}
    assert values['skipped_non_finite'] == '1' and values['dropped_step_no_match:marker_pose'] == '1'
    # the dropped step is a loss within the episode: the filter restarts, no second episode
    assert values['steps'] == '5' and values['episodes'] == '1'
    assert values['restarts_after_loss'] == '1'


def test_goal_values_from_pose_and_float64_messages():
    import math
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64
    from star_ros.control import load_control_spec
    from star_ros.nodes.controller import goal_values
    from star_ros.taskspec import load_task_spec
    push = load_control_spec(load_task_spec('push'))
    pose = PoseStamped()
    pose.pose.position.x = 0.71
    assert goal_values(push, pose) == [0.71]
    mill = load_control_spec(load_task_spec('mill'))
    assert goal_values(mill, Float64(data=-0.5)) == [-0.5]
    yaw = push.__class__(**{**push.__dict__, 'goal_fields': ('yaw',)})
    pose.pose.orientation.z, pose.pose.orientation.w = math.sin(0.3), math.cos(0.3)
    assert goal_values(yaw, pose) == pytest.approx([0.6])
