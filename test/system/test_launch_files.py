"""The launch files in launch/, run by launch's own LaunchService (what `ros2 launch` runs)
against an ament prefix holding star_ros (executables in lib/star_ros, launch and config in
share/star_ros).  Skipped when launch_ros is not importable (it is not on the registry; see
DEVELOPERS.md for a venv that has it)."""
import os
import signal
import sys
import time

import pytest

from ros_helpers import PY, REPO, ros_env, start, stop

launch_ros = pytest.importorskip('launch_ros', reason='launch_ros is not importable '
                                 '(not on the registry; `ros2 launch` checks are by hand)')
pytestmark = [pytest.mark.dds, pytest.mark.slow,
              pytest.mark.filterwarnings('ignore::DeprecationWarning')]

RUN = '''
import sys
from launch import LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
path, args = sys.argv[1], [a.split(':=', 1) for a in sys.argv[2:]]
service = LaunchService()
service.include_launch_description(IncludeLaunchDescription(
    PythonLaunchDescriptionSource(path), launch_arguments=args))
sys.exit(service.run())
'''
EXECUTABLES = {'estimator': 'estimator', 'lifecycle_estimator': 'estimator.lifecycle',
               'sim': 'sim', 'recorder': 'recorder'}


@pytest.fixture(scope='module')
def prefix(tmp_path_factory):
    """An ament prefix with star_ros installed as colcon would (wrappers run this checkout)."""
    root = tmp_path_factory.mktemp('prefix')
    index = root / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'star_ros').write_text('')
    share = root / 'share' / 'star_ros'
    for sub, pattern in (('launch', '*.launch.py'), ('config', '*.yaml')):
        (share / sub).mkdir(parents=True)
        for f in (REPO / sub).glob(pattern):
            (share / sub / f.name).write_text(f.read_text())
    (share / 'package.xml').write_text((REPO / 'package.xml').read_text())
    lib = root / 'lib' / 'star_ros'
    lib.mkdir(parents=True)
    for exe, module in EXECUTABLES.items():
        (lib / exe).write_text(f'#!{PY}\nimport sys\nfrom star_ros.nodes.{module} import main\n'
                               f'sys.exit(main())\n')
        (lib / exe).chmod(0o755)
    return root


def launch(prefix, env, name, **args):
    path = prefix / 'share' / 'star_ros' / 'launch' / name
    env = dict(env, AMENT_PREFIX_PATH=f'{prefix}{os.pathsep}{env.get("AMENT_PREFIX_PATH", "")}')
    return start([PY, '-c', RUN, str(path), *[f'{k}:={v}' for k, v in args.items()]], env)


class Graph:
    """An rclpy node of this process watching the graph and /diagnostics."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('launch_watcher', context=self.context)
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.status = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_diag(self, msg):
        for st in msg.status:
            self.status[st.name] = (msg.header.stamp.sec, st)

    def spin(self, seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            self.ex.spin_once(timeout_sec=0.05)
        return until()

    def names(self):
        return {ns.rstrip('/') + '/' + n for n, ns in self.node.get_node_names_and_namespaces()}

    def close(self):
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def graph():
    g = Graph()
    yield g
    g.close()


def finish(proc):
    rc, out, err = stop(proc, sig=signal.SIGINT, timeout=20)
    return rc, out + err


def test_estimator_launch_namespace_and_sim_time(prefix, tiny_model, tmp_path, graph):
    proc = launch(prefix, ros_env(tmp_path), 'estimator.launch.py', model_file=tiny_model,
                  namespace='left', use_sim_time='true')
    try:
        name = '/left/estimator: phase estimation'
        ok = graph.spin(40, lambda: name in graph.status)
        graph.spin(10, lambda: '/left/estimator' in graph.names())
        names = graph.names()
    finally:
        rc, log = finish(proc)
    assert ok, log
    assert '/left/estimator' in names
    sec, st = graph.status[name]
    assert sec == 0          # use_sim_time reached the node: no /clock here, so its time is 0
    values = {kv.key: kv.value for kv in st.values}
    assert values['model_file'] == str(tiny_model) and values['task'] == 'tiny'
    assert rc == 0, log


def test_estimator_launch_managed(prefix, tiny_model, tmp_path, graph):
    proc = launch(prefix, ros_env(tmp_path), 'estimator.launch.py', model_file=tiny_model,
                  managed='true')
    try:
        ok = graph.spin(40, lambda: any(s == '/estimator/change_state' for s, _ in
                                        graph.node.get_service_names_and_types()))
        phase_publishers = graph.node.count_publishers('/phase')
    finally:
        rc, log = finish(proc)
    assert ok, log
    assert phase_publishers == 0          # unconfigured until someone drives the lifecycle
    assert rc == 0, log


def test_two_arms_launch(prefix, tiny_model, push_model, tmp_path, graph):
    proc = launch(prefix, ros_env(tmp_path), 'two_arms.launch.py', left_model=push_model,
                  right_model=tiny_model)
    names = {'/left/estimator: phase estimation', '/right/estimator: phase estimation'}
    try:
        ok = graph.spin(40, lambda: names <= set(graph.status))
        subs = {t: graph.node.count_subscribers(t) for t in
                ('/left/marker_pose', '/right/hand_pose', '/hand_pose')}
    finally:
        rc, log = finish(proc)
    assert ok, (graph.status.keys(), log)
    assert subs == {'/left/marker_pose': 1, '/right/hand_pose': 1, '/hand_pose': 0}
    assert {graph.status[n][1].hardware_id for n in names} == {'left_arm', 'right_arm'}
    assert rc == 0, log


def test_sim_demo_launch_runs_an_episode(prefix, push_model, tmp_path, graph):
    from star_ros_interfaces.msg import PhaseEstimate
    got = []
    graph.node.create_subscription(PhaseEstimate, '/phase', got.append, 100)
    proc = launch(prefix, ros_env(tmp_path), 'sim_demo.launch.py', model_file=push_model,
                  real_time_factor='5.0', seed='5000', episodes='0')
    # the sim waits for the estimator, not for this watcher, which may miss the first
    # episode: wait for an episode seen from its first step to its last (push: 30 transitions)

    def whole_episode():
        steps = {}
        for m in got:
            steps.setdefault(m.episode, []).append(m.step)
        return [e for e, s in steps.items() if s == list(range(31))]
    try:
        ok = graph.spin(60, whole_episode)
        graph.spin(10, lambda: {'/estimator', '/sim'} <= graph.names())   # names: discovery
        names = graph.names()
    finally:
        rc, log = finish(proc)
    assert ok, (len(got), log)
    assert {'/estimator', '/sim'} <= names and '/recorder' not in names     # no bag: no recorder
    assert all(m.phase_names == ['free', 'stiction', 'sliding'] for m in got)
    assert rc == 0, log


def test_sim_demo_launch_records_every_step(prefix, push_model, tmp_path, graph):
    """With `bag` set, the recorder holds every step of the episode on `phase` (it subscribes at
    start, so none is published before it reads), the inputs, and closes the bag on SIGINT."""
    from star_ros import bags
    bag = tmp_path / 'live'
    proc = launch(prefix, ros_env(tmp_path), 'sim_demo.launch.py', model_file=push_model,
                  real_time_factor='4.0', seed='5001', episodes='1', bag=str(bag))
    seen = set()

    def sim_gone():             # the sim exits after its episode; the others run on
        names = graph.names()
        seen.update(names)
        return '/sim' in seen and '/sim' not in names
    try:
        ok = graph.spin(90, sim_gone)
        graph.spin(1.5)         # the last outputs reach the recorder
    finally:
        rc, log = finish(proc)
    assert ok and rc == 0, log
    commands = list(bags.read_messages(bag, topics=['command']))
    phase = list(bags.read_messages(bag, topics=['phase']))
    assert len(commands) == 31, log
    assert [(m.msg.episode, m.msg.step) for m in phase] == [(1, k) for k in range(31)], log
    stamps = [m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec for m in phase]
    assert stamps == [m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec
                      for m in commands]
