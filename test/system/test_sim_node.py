"""The ROS bridge: ``sim`` started as its own process speaks its topics over DDS to an rclpy
subscriber in another process (and takes its actions from an external controller)."""
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.dds

# The listener (another process): collects every simulator topic, optionally acts as the
# external controller (answers each state with a command stamped like it), prints JSON.
LISTENER = r'''
import json, sys, time
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from geometry_msgs.msg import PoseStamped, WrenchStamped
from std_msgs.msg import Int32

want_phases, controller, timeout = int(sys.argv[1]), sys.argv[2] == 'external', float(sys.argv[3])
types = {'clock': Clock, 'joint_states': JointState, 'desired_joint_states': JointState,
         'finger_torques': JointState, 'wrench': WrenchStamped, 'hand_pose': PoseStamped, 'desired_hand_pose': PoseStamped,
         'marker_pose': PoseStamped, 'command': JointState, 'true_phase': Int32}
rclpy.init()
node = Node('sim_listener')
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE)
got = {t: [] for t in types}
cmd_pub = node.create_publisher(JointState, 'command', qos) if controller else None

def stamp(m):
    if hasattr(m, 'header'):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    if hasattr(m, 'clock'):
        return m.clock.sec * 10**9 + m.clock.nanosec
    return None

def make_cb(topic):
    def cb(m):
        rec = {'stamp': stamp(m)}
        if topic == 'joint_states':
            rec.update(n=len(m.name), first=m.name[0], last=m.name[-1], npos=len(m.position),
                       neff=len(m.effort))
        elif topic in ('hand_pose', 'desired_hand_pose', 'marker_pose'):
            rec.update(x=m.pose.position.x, frame=m.header.frame_id)
        elif topic == 'command':
            rec.update(name=list(m.name), position=list(m.position))
        elif topic == 'wrench':
            f = m.wrench.force
            rec.update(frame=m.header.frame_id, force=[f.x, f.y, f.z])
        elif topic == 'true_phase':
            rec.update(data=m.data)
        got[topic].append(rec)
        if controller and topic == 'marker_pose':     # the last state topic of a step
            c = JointState()
            c.header.stamp = m.header.stamp
            c.name = ['push_dx', 'push_dy']
            c.position = [0.02, 0.0]
            cmd_pub.publish(c)
    return cb

for t, ty in types.items():
    if controller and t == 'command':
        continue
    node.create_subscription(ty, t, make_cb(t), qos)
end = time.monotonic() + timeout
while time.monotonic() < end and len(got['true_phase']) < want_phases:
    rclpy.spin_once(node, timeout_sec=0.05)
print(json.dumps(got))
node.destroy_node()
rclpy.try_shutdown()
'''


def ros_env(tmp_path):
    env = dict(os.environ)
    home = tmp_path / 'roshome'
    (home / 'log').mkdir(parents=True, exist_ok=True)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_HOME=str(home),
               ROS_LOG_DIR=str(home / 'log'), PYTHONUNBUFFERED='1',
               ROS_DOMAIN_ID=str(80 + os.getpid() % 20))
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    return env


def stop(proc, wait=0.0, timeout=10.0):
    """Let the process run up to ``wait`` s, then SIGINT, then SIGKILL after ``timeout`` s."""
    try:
        out, err = proc.communicate(timeout=wait) if wait > 0 else (None, None)
        if out is not None:
            return proc.returncode, out, err
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(proc.pid, signal.SIGINT)
    except ProcessLookupError:
        pass
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=5)
    return proc.returncode, out, err


def run_pair(tmp_path, sim_args, want_phases, controller='exploration', timeout=40.0):
    env = ros_env(tmp_path)
    listener = subprocess.Popen([sys.executable, '-c', LISTENER, str(want_phases), controller,
                                 str(timeout)], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    sim = subprocess.Popen([sys.executable, '-m', 'star_ros.nodes.sim', '--ros-args', *sim_args],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    try:
        rc_l, out, err_l = stop(listener, wait=timeout + 15)
    finally:
        rc_s, _, err_s = stop(sim)
    assert rc_l == 0, err_l
    assert rc_s == 0, err_s[-2000:]
    return json.loads(out), err_s


def test_sim_node_publishes_the_architecture_topics(tmp_path):
    got, log = run_pair(tmp_path, ['-p', 'task:=push', '-p', 'real_time_factor:=5',
                                   '-p', 'seed:=2', '-p', 'wait_for_subscribers:=1'],
                        want_phases=40)
    assert len(got['true_phase']) >= 40, {t: len(v) for t, v in got.items()}
    for topic in ('clock', 'joint_states', 'desired_joint_states', 'finger_torques', 'wrench',
                  'hand_pose', 'desired_hand_pose', 'marker_pose', 'command'):
        assert len(got[topic]) >= 40, topic
    # the wrist sensor: in the palm frame, the hand's weight (~9 N) at least, stamped per state
    assert got['wrench'][0]['frame'] == 'right_palm'
    assert all(8.0 < math.hypot(*w['force']) < 200.0 for w in got['wrench'])
    assert [w['stamp'] for w in got['wrench']] == [m['stamp'] for m in got['joint_states']]
    js = got['joint_states'][0]
    assert (js['n'], js['npos'], js['neff']) == (44, 44, 44)
    assert (js['first'], js['last']) == ('left_iiwa_joint_1', 'right_little_joint_3')
    assert got['hand_pose'][0]['frame'] == 'world'
    assert got['command'][0]['name'] == ['push_dx', 'push_dy']
    # every command is stamped like a state; the sim clock advances 0.1 s per step and jumps
    # by more than the episode gap between episodes
    state_stamps = {m['stamp'] for m in got['joint_states']}
    assert all(c['stamp'] in state_stamps for c in got['command'])
    clocks = [c['stamp'] for c in got['clock']]
    steps = {b - a for a, b in zip(clocks, clocks[1:])}
    assert 100_000_000 in steps and max(steps) >= 1_000_000_000
    assert set(m['data'] for m in got['true_phase']) == {0, 1, 2}
    # the simulator waited for the subscriber: nothing of the first episode was lost
    assert clocks[0] == 1_000_000_000
    assert [m['data'] for m in got['true_phase'][:30]] == sorted(m['data'] for m in
                                                                 got['true_phase'][:30])
    assert 'episode 1' in log


def test_sim_node_takes_actions_from_an_external_controller(tmp_path):
    got, _ = run_pair(tmp_path, ['-p', 'task:=push', '-p', 'controller:=external',
                                 '-p', 'real_time_factor:=0', '-p', 'max_steps:=10'],
                      want_phases=15, controller='external')
    xs = [m['x'] for m in got['desired_hand_pose']]
    assert len(xs) >= 12
    # the set-point advances by the controller's 2 cm per step (not the policy's 1 cm)
    d = [round(b - a, 6) for a, b in zip(xs, xs[1:])]
    assert d.count(0.02) >= 8, d


def test_sim_node_exits_by_itself_after_its_episodes(tmp_path):
    env = ros_env(tmp_path)
    sim = subprocess.Popen([sys.executable, '-m', 'star_ros.nodes.sim', '--ros-args',
                            '-p', 'task:=mill', '-p', 'episodes:=1', '-p', 'real_time_factor:=0',
                            '-p', 'seed:=4'], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, start_new_session=True)
    rc, _, err = stop(sim, wait=60)
    assert rc == 0, err[-2000:]
    assert "done: {'episodes': 1" in err


# Two simulated arms in ONE process (module-level SimNode, subclassed), namespaced /left and
# /right on one executor; only /left publishes the clock, which is /clock whatever the namespace.
TWO_ARMS = r'''
import json, sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from geometry_msgs.msg import WrenchStamped
from star_ros.nodes.sim import SimNode

class CountingSim(SimNode):
    """A subclass, as a user would write one: counts the states it published."""
    def _publish_state(self):
        super()._publish_state()
        self.states = getattr(self, 'states', 0) + 1

rclpy.init()
sims = [CountingSim(namespace=ns, parameter_overrides=[
            Parameter('real_time_factor', value=0.0), Parameter('seed', value=i),
            Parameter('publish_clock', value=ns == 'left'),
            Parameter('wait_for_subscribers', value=1),
            Parameter('wait_topics', value=['wrench'])])
        for i, ns in enumerate(('left', 'right'))]
listener = Node('listener')
got = {'/clock': [], '/left/wrench': [], '/right/wrench': []}
for topic, ty in (('/clock', Clock), ('/left/wrench', WrenchStamped), ('/right/wrench', WrenchStamped)):
    listener.create_subscription(ty, topic, lambda m, t=topic: got[t].append(1), 100)
ex = SingleThreadedExecutor()
for n in (*sims, listener):
    ex.add_node(n)
end = time.monotonic() + 60
while time.monotonic() < end and min(len(v) for v in got.values()) < 20:
    ex.spin_once(timeout_sec=0.05)
graph = {ns: sorted(t for t, _ in listener.get_publisher_names_and_types_by_node('sim', '/' + ns))
         for ns in ('left', 'right')}
out = {'got': {k: len(v) for k, v in got.items()}, 'clock_publishers': listener.count_publishers('/clock'),
       'graph': graph,
       'states': [s.states for s in sims]}
for n in sims:
    n.close()
    n.destroy_node()
print(json.dumps(out))
rclpy.try_shutdown()
'''


def test_two_namespaced_sims_in_one_process_share_one_absolute_clock(tmp_path):
    env = ros_env(tmp_path)
    proc = subprocess.run([sys.executable, '-c', TWO_ARMS], env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert min(out['got'].values()) >= 20, out
    assert out['clock_publishers'] == 1
    left, right = out['graph']['left'], out['graph']['right']
    assert '/clock' in left and '/clock' not in right
    assert '/left/wrench' in left and '/left/desired_hand_pose' in left
    assert '/right/wrench' in right and not any(t.startswith('/left/') for t in right)
    assert all(s >= 20 for s in out['states'])
