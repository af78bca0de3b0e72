"""Test-wide environment: the ROS sandbox (star_ros.nodes.runtime.sandbox) set before anything
imports rclpy: DDS confined to loopback, a writable ROS_HOME, and the user's ROS_DOMAIN_ID, or
when none is set one domain per test process, so parallel runs on one machine never see each
other's nodes (shared memory transport is not isolated by network namespaces; distinct domains
are what keeps runs apart).
"""
from star_ros.nodes.runtime.sandbox import enter_sandbox

enter_sandbox()


# -- fixtures of the ROS-side tests (recorder -> trainer -> estimator chain) ------------------
import subprocess  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(scope='session')
def tiny_data(tmp_path_factory):
    """A synthetic TINY_SPEC bag (3 episodes, sqlite3), its spec file and the true episodes."""
    import numpy as np
    import yaml
    from ros_helpers import TINY_SPEC, TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag
    d = tmp_path_factory.mktemp('tiny')
    rng = np.random.default_rng(7)
    eps = [tiny_episode(rng, T=40) for _ in range(4)]
    bag = write_bag(d / 'source_bag', tiny_stream(eps, Factory('rosbags')), TINY_TYPES)
    spec = d / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    return {'dir': d, 'bag': bag, 'spec': spec, 'episodes': eps}


@pytest.fixture(scope='session')
def recorded_bags(tiny_data, tmp_path_factory):
    """The synthetic bag replayed over DDS and recorded by two recorders (sqlite3 and mcap),
    one stopped with SIGINT, the other with SIGTERM."""
    import signal
    from ros_helpers import PY, REPO, ros_env, start, stop
    d = tmp_path_factory.mktemp('rec')
    env = ros_env(d)
    recs = {}
    # sqlite3: topics and types from the task spec, stopped with SIGINT;
    # mcap: bare topic names (types discovered from the graph), stopped with SIGTERM
    for storage, sig, what in (('sqlite3', signal.SIGINT, f'task_spec:={tiny_data["spec"]}'),
                               ('mcap', signal.SIGTERM, 'topics:=[hand_pose,command,true_phase]')):
        out = d / f'bag_{storage}'
        recs[storage] = (start([PY, '-m', 'star_ros.nodes.recorder', '--ros-args',
                                '-p', what, '-p', f'output:={out}', '-p', f'storage:={storage}',
                                '-p', 'discovery_period:=0.1'], env), out, sig)
    try:
        feed = subprocess.run([PY, str(REPO / 'test' / 'ros_tool.py'), '--bag', str(tiny_data['bag']),
                               '--out', str(d / 'feed.json'), '--outputs', '', '--unwatched', '',
                               '--min-subs', '2', '--rate', '40', '--quiet', '0.3',
                               '--timeout', '30'],
                              env=env, capture_output=True, text=True, timeout=45)
        assert feed.returncode == 0, feed.stderr
        import time
        time.sleep(0.5)
    finally:
        results = {}
        for storage, (proc, out, sig) in recs.items():
            results[storage] = (out, *stop(proc, sig))
    return results


@pytest.fixture(scope='session')
def trained_model(recorded_bags, tiny_data, tmp_path_factory):
    """`trainer` (the CLI, as a process) on the two bags written by the recorder."""
    from ros_helpers import PY
    d = tmp_path_factory.mktemp('model')
    out = d / 'tiny.npz'
    bags = [str(recorded_bags['sqlite3'][0]), str(recorded_bags['mcap'][0])]
    proc = subprocess.run([PY, '-m', 'star_ros.nodes.trainer', *bags, '--task',
                           str(tiny_data['spec']), '--phases', '2', '--out', str(out),
                           '--seed', '3', '--restarts', '2'],
                          capture_output=True, text=True, timeout=120)
    return {'path': out, 'proc': proc, 'bags': bags}


@pytest.fixture(scope='session')
def tiny_model(tiny_data, tmp_path_factory):
    """A STAR model of TINY_SPEC fitted in-process on the synthetic episodes (no recorder or
    trainer in between: for the tests about the node, not the chain)."""
    from ros_helpers import TINY_SPEC
    from star_ros.model import StarModel, save_model
    from star_ros.taskspec import load_task_spec
    spec = load_task_spec(TINY_SPEC)
    trajs = [(s, a) for s, a, _ in tiny_data['episodes']]
    model = StarModel(n_phases=2, dynamics='b_only', features=spec.feature_spec(),
                      random_state=0, max_iter=30).fit(trajs)
    path = tmp_path_factory.mktemp('tiny_model') / 'tiny.npz'
    save_model(path, model, metadata={'task_spec': spec.to_dict(),
                                      'phase_names': ['slow', 'fast']})
    return path


@pytest.fixture(scope='session')
def push_model(tmp_path_factory):
    """A quick STAR model of the shipped push spec (3 simulated episodes, 10 EM iterations):
    good enough to run the estimator on the simulator's topics, not to segment well."""
    from star_ros.assembler import trajectories_from_bags
    from star_ros.model import StarModel, save_model
    from star_ros.sim.dataset import write_dataset
    from star_ros.taskspec import load_task_spec
    d = tmp_path_factory.mktemp('push_model')
    bags = write_dataset(d / 'bags', 'push', 3, seed=1, workers=1)
    spec = load_task_spec('push')
    eps = trajectories_from_bags(bags, spec)
    model = StarModel(n_phases=3, dynamics='b_only', features=spec.feature_spec(),
                      random_state=0, max_iter=10).fit([(e.states, e.actions) for e in eps])
    path = d / 'push.npz'
    save_model(path, model, metadata={'task_spec': spec.to_dict()})
    return path
