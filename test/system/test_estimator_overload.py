"""The estimator over real DDS under faults: 50,000 messages back to back (losses in the
middleware and in the node's queues) with every missing step accounted, and two estimators
of the same name and namespace named in an ERROR status."""
import time

import numpy as np
import pytest

from ros_helpers import PY, ros_env, start, stop

pytestmark = [pytest.mark.dds, pytest.mark.filterwarnings('ignore::DeprecationWarning')]

S = 1_000_000_000
DT = S // 10


class Graph:
    """An rclpy node of the test's own, in its own context, spun by hand."""

    def __init__(self, name):
        import rclpy
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.diags = []
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        self.diag_sub = self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self.diags.append,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def spin(self, seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            self.executor.spin_once(timeout_sec=0.01)
        return until()

    def statuses(self):
        return [st for arr in self.diags for st in arr.status]

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def values(st):
    return {kv.key: kv.value for kv in st.values}


@pytest.mark.parametrize('executor', ['default', 'single_threaded'])
def test_fifty_thousand_messages_back_to_back_every_missing_step_accounted(tiny_model, tmp_path,
                                                                            executor):
    """25,000 steps (hand_pose + command) published as fast as Python can, best effort, into
    an estimator with a short queue: whatever is lost, sent = estimated + dropped + missed,
    and it stays one episode (losses are not episode starts).  Under the default executor
    (rclpy's EventsExecutor, no message info) at least 99 %: before, it accounted for 4,904
    of 25,000 here (the losses from the full queue passed for episodes)."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    env = ros_env(tmp_path)
    est = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
                 f'model_file:={tiny_model}', '-p', 'diagnostics_period:=0.3',
                 '-p', 'input_qos_depth:=20',
                 *([] if executor == 'default' else ['-p', f'executor:={executor}'])], env)
    g = Graph('overload_driver')
    try:
        qos = QoSProfile(depth=20, reliability=ReliabilityPolicy.BEST_EFFORT)
        pose_pub = g.node.create_publisher(PoseStamped, 'hand_pose', qos)
        cmd_pub = g.node.create_publisher(JointState, 'command', qos)
        from star_ros.msg import PhaseEstimate
        phase = []
        phase_sub = g.node.create_subscription(
            PhaseEstimate, 'phase', phase.append,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        assert g.spin(60, lambda: pose_pub.get_subscription_count() > 0
                      and cmd_pub.get_subscription_count() > 0
                      and phase_sub.get_publisher_count() > 0
                      and g.diag_sub.get_publisher_count() > 0), 'the estimator never matched'
        g.spin(0.3)
        pose, cmd = PoseStamped(), JointState(name=['u'], position=[0.1])
        n = 25_000
        x = 0.2 + 0.1 * np.sin(np.arange(n) / 50.0)

        def send(k):
            t = S + k * DT
            pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(t, S)
            cmd.header.stamp = pose.header.stamp
            pose.pose.position.x = float(x[k])
            pose_pub.publish(pose)
            cmd_pub.publish(cmd)
        lead, tail = 10, 10
        # a clean start, answered: 10 steps back to back (within the queue: none lost), so
        # that messages wait once and the default executor's node has taken a sequence
        # number to compare with before its queue ever overflows (docs/ros.md)
        for k in range(lead):
            send(k)
        g.spin(0.5)
        # the accounting starts at the first step the node took (a node still busy starting
        # up takes its first message late: what came before is unknown to it)
        assert g.spin(30, lambda: len(phase) > 0), 'no estimate for the first steps'
        first = (phase[0].header.stamp.sec * S + phase[0].header.stamp.nanosec - S) // DT
        t0 = time.monotonic()
        for k in range(lead, n - tail):            # ... 49,960 messages back to back ...
            send(k)
        burst = time.monotonic() - t0
        g.spin(0.5)
        for k in range(n - tail, n):               # ... and a clean end
            send(k)
            g.spin(0.02)

        def settled():
            ours = [st for st in g.statuses() if st.name.startswith('/estimator')]
            if len(ours) < 2:
                return False
            a, b = values(ours[-2]), values(ours[-1])
            return a['steps'] == b['steps'] and int(b['steps']) > 0 and \
                time.monotonic() - t0 > burst + 1.5
        assert g.spin(60, settled), g.statuses()[-1:]
        v = values([st for st in g.statuses() if st.name.startswith('/estimator')][-1])
    finally:
        g.close()
        rc, _, err = stop(est)
    assert rc == 0, err[-2000:]
    steps, missed = int(v['steps']), int(v['missed_steps'])
    dropped = sum(int(val) for key, val in v.items() if key.startswith('dropped_step_')
                  and ':' in key)
    withheld = int(v['non_finite_outputs']) + int(v['filter_errors'])
    print(f'sent {n} steps ({n - first} from the first the node took) in {burst:.2f} s: estimated {steps}, dropped {dropped}, missed '
          f'{missed} (in {v.get("loss_gaps")} gaps > episode_gap), lost_messages '
          f'{v.get("lost_messages")}, sequence_gaps {v.get("sequence_gaps")}, restarts_after_loss {v["restarts_after_loss"]}, '
          f'episodes {v["episodes"]}, skipped {v["skipped_total"]} '
          f'{ {k: x for k, x in v.items() if k.startswith(("skipped", "dropped", "jumps"))} }')
    accounted = steps + dropped + missed + withheld
    if executor == 'single_threaded':      # every message's sequence number: exact
        assert accounted == n - first, (first, sorted(v.items()))
        assert int(v['episodes']) == 1, v
    else:
        # the EventsExecutor hands over no message info: the numbers come from the messages
        # the node takes itself while others wait (sequence.py); under load a lost stretch
        # can still pass for an episode (1 run in 11 here: 51 steps of 25,000)
        assert accounted >= 0.99 * (n - first), (first, sorted(v.items()))
        assert int(v['episodes']) <= 3, v
    assert steps < n or int(v['restarts_after_loss']) == 0


def test_two_estimators_of_one_name_are_named_in_an_error(tiny_model, tmp_path):
    env = ros_env(tmp_path)
    args = [PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
            f'model_file:={tiny_model}', '-p', 'diagnostics_period:=0.3']
    a, b = start(args, env), start(args, env)
    g = Graph('duplicate_watch')
    try:
        def named():
            # the names show up in the graph before the publishers' gids do: wait for both
            return any(st.level == b'\x02' and 'nodes are named /estimator' in st.message
                       and 'their publishers: ' in values(st).get('duplicate_name', '')
                       for st in g.statuses())
        found = g.spin(60, named)
        errors = [st for st in g.statuses() if st.level == b'\x02'
                  and 'their publishers: ' in values(st).get('duplicate_name', '')]
    finally:
        g.close()
        results = [stop(p) for p in (a, b)]
    assert found, [(st.name, st.message) for st in g.statuses()[-4:]]
    st = errors[-1]
    assert st.name == '/estimator: phase estimation'
    assert st.message.startswith('2 nodes are named /estimator')
    # the two publishers of `phase` are named by their gids
    gids = values(st)['duplicate_name'].split('their publishers: ')[1].split(')')[0].split(', ')
    assert len(gids) == 2 and gids[0] != gids[1]
    for rc, _, err in results:
        assert rc == 0, err[-2000:]
    assert any('ERROR' in err and 'nodes are named /estimator' in err for _, _, err in results)
