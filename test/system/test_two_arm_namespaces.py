"""Two arms in one graph, as ROS does namespaces: estimators and simulators under /left and
/right with use_sim_time.  Each estimator gets only its own arm's inputs, sim time (one /clock,
absolute) works in both, and /diagnostics (absolute) carries both statuses."""
import time

import pytest

from ros_helpers import PY, ros_env, start, stop

pytestmark = [pytest.mark.dds, pytest.mark.slow,
              pytest.mark.filterwarnings('ignore::DeprecationWarning')]

INPUT_POSES = ('hand_pose', 'desired_hand_pose', 'marker_pose')   # config/push.yaml's inputs
ARMS = {'left': {'max_steps': 18, 'seed': 3, 'publish_clock': 'true'},
        'right': {'max_steps': 12, 'seed': 4, 'publish_clock': 'false'}}


def test_two_namespaced_arms_with_sim_time(push_model, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from star_ros_interfaces.msg import PhaseEstimate
    from star_ros.sim.dataset import FIRST_STAMP_NS

    env = ros_env(tmp_path)
    procs = {}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('collector', context=context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    got = {arm: {'phase': [], 'command': []} for arm in ARMS}
    diags = []
    phase_subs = {}

    def stamp(m):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    for arm in ARMS:
        phase_subs[arm] = node.create_subscription(
            PhaseEstimate, f'/{arm}/phase', lambda m, a=arm: got[a]['phase'].append(m), qos)
        node.create_subscription(JointState, f'/{arm}/command',
                                 lambda m, a=arm: got[a]['command'].append(stamp(m)), qos)
        for topic in INPUT_POSES:
            node.create_subscription(PoseStamped, f'/{arm}/{topic}', lambda m: None, qos)
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: diags.append((stamp(m), m.status[0])), qos)

    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)

    def spin(seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            ex.spin_once(timeout_sec=0.02)
    try:
        for arm in ARMS:
            procs[f'estimator_{arm}'] = start(
                [PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-r', f'__ns:=/{arm}',
                 '-p', f'model_file:={push_model}', '-p', 'use_sim_time:=true',
                 '-p', f'hardware_id:={arm}_arm', '-p', 'diagnostics_period:=0.25',
                 '-p', 'input_reliability:=reliable'], env)
        # this collector's own readers matched to each estimator's phase writer (a graph count
        # of publishers is not enough: discovery can list a writer before the local reader
        # matched it, and a step published in between is lost to the collector)
        spin(60, lambda: all(s.get_publisher_count() == 1 for s in phase_subs.values()))
        assert {a: s.get_publisher_count() for a, s in phase_subs.items()} == \
            {a: 1 for a in ARMS}, {k: p.poll() for k, p in procs.items()}
        for arm, cfg in ARMS.items():
            # each sim waits until its estimator and this collector read every topic the
            # estimator reads; the clock's sim also until both estimators read /clock
            wait_topics = (*INPUT_POSES, 'command') + (('clock',) if cfg['publish_clock'] ==
                                                       'true' else ())
            procs[f'sim_{arm}'] = start(
                [PY, '-m', 'star_ros.nodes.sim', '--ros-args', '-r', f'__ns:=/{arm}',
                 '-p', 'task:=push', '-p', 'episodes:=1', '-p', 'real_time_factor:=4.0',
                 '-p', 'wait_for_subscribers:=2', '-p', 'wait_timeout:=60.0',
                 '-p', f'wait_topics:=[{", ".join(wait_topics)}]',
                 *[a for k, v in cfg.items() for a in ('-p', f'{k}:={v}')]], env)
        clock_publishers = set()        # while the sims run: who publishes /clock

        def sims_done():
            clock_publishers.add(node.count_publishers('/clock'))
            return all(procs[f'sim_{a}'].poll() is not None for a in ARMS)
        spin(90, sims_done)
        spin(2.0)
        alive = {k: p.poll() is None for k, p in procs.items() if k.startswith('estimator')}
    finally:
        results = {k: stop(p) for k, p in procs.items()}
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    for k, (rc, _, err) in results.items():
        assert rc == 0, (k, err)
    assert all(alive.values()), results
    logs = {k: err[-2000:] for k, (_, _, err) in results.items()}   # shown when a check fails
    for arm, cfg in ARMS.items():
        commands, phase = got[arm]['command'], got[arm]['phase']
        assert len(commands) == cfg['max_steps'] + 1, (arm, len(commands), logs)
        # one estimate per step of this arm, stamped with this arm's steps: nothing from the other
        assert [stamp(m) for m in phase] == commands, (arm, logs)
        assert [m.step for m in phase] == list(range(len(commands)))
        assert {m.episode for m in phase} == {1}
    by_name = {}
    for st_ns, status in diags:
        by_name.setdefault(status.name, []).append((st_ns, status))
    assert set(by_name) == {'/left/estimator: phase estimation',
                            '/right/estimator: phase estimation'}, set(by_name)
    last_sim_ns = max(max(got[a]['command']) for a in ARMS)
    for arm in ARMS:
        statuses = by_name[f'/{arm}/estimator: phase estimation']
        values = {kv.key: kv.value for kv in statuses[-1][1].values}
        assert statuses[-1][1].hardware_id == f'{arm}_arm'
        assert int(values['steps']) == ARMS[arm]['max_steps'] + 1
        assert values['skipped_total'] == '0'
        # sim time from the one /clock: status stamps within the simulated time, far from
        # the wall clock, and the age of the last step measured on it
        sim_stamps = [s for s, _ in statuses if s > 0]
        assert sim_stamps and all(FIRST_STAMP_NS <= s <= last_sim_ns + 10**9
                                  for s in sim_stamps), (arm, [s for s, _ in statuses], logs)
        assert 'stamp_age_ms_last' in values and abs(float(values['stamp_age_ms_last'])) < 1000
    assert max(clock_publishers) == 1          # the left sim only
