"""Headless dataset mode: bags with the topics, messages and order of docs/architecture.md,
byte-identical for the same seed, decoded by rosbags and turned into the paper's state vectors
by the task specs."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from star_ros import bags as bagstore
from star_ros.sim import hand as H
from star_ros.sim.dataset import write_dataset
from star_ros.sim.messages import STATE_TOPICS, TOPICS

REPO = Path(__file__).resolve().parents[2]
PUSH_SPEC = REPO / 'config' / 'push.yaml'
MILL_SPEC = REPO / 'config' / 'mill.yaml'
STEP_ORDER = ['clock', *STATE_TOPICS, 'command']


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp('sim_dataset')
    push = write_dataset(out, 'push', 2, seed=5, workers=1)
    mill = write_dataset(out, 'mill', 2, seed=5, workers=1)
    return out, push, mill


def raw_messages(bag):
    """(topic, log time, CDR bytes) in the order of the bag's storage."""
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)], default_typestore=bagstore.typestore()) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def test_bags_have_the_architecture_topics_and_counts(dataset):
    out, push, mill = dataset
    assert [p.name for p in push] == ['push_000', 'push_001']
    for bag in push + mill:
        info = json.loads((bag / 'episode_info.json').read_text())
        T = info['n_transitions']
        topics = bagstore.bag_topics(bag)
        assert set(topics) == {'/' + t for t in TOPICS}
        for t, mt in TOPICS.items():
            assert topics['/' + t][0] == mt
        for t in STATE_TOPICS + ('clock', 'command'):
            assert topics['/' + t][1] == T + 1, t
        assert topics['/true_phase'][1] == T
    catalogue = json.loads((out / 'dataset.json').read_text())
    assert [e['bag'] for e in catalogue['episodes']] == ['push_000', 'push_001', 'mill_000',
                                                          'mill_001']


def test_messages_decode_and_follow_the_per_step_order(dataset):
    _, push, mill = dataset
    for bag in (push[0], mill[0]):
        info = json.loads((bag / 'episode_info.json').read_text())
        msgs = list(bagstore.read_messages(bag))
        T = info['n_transitions']
        step_ns = info['step_ns']
        t0 = info['start_stamp_ns']
        # group by log time: step k holds clock, the state topics and command (stamped t_k),
        # then the label of transition k-1 comes first (published after the physics step)
        by_time = {}
        for m in msgs:
            by_time.setdefault(m.log_time_ns, []).append(m)
        assert sorted(by_time) == [t0 + k * step_ns for k in range(T + 1)]
        labels = []
        for k, t in enumerate(sorted(by_time)):
            names = [m.topic for m in by_time[t]]
            if k > 0:
                assert names[0] == 'true_phase'
                labels.append(by_time[t][0].msg.data)
                names = names[1:]
            assert names == STEP_ORDER, names
            for m in by_time[t]:
                if hasattr(m.msg, 'header'):
                    assert m.msg.header.stamp.sec * 10**9 + m.msg.header.stamp.nanosec == t
            clock = by_time[t][-len(STEP_ORDER)].msg
            assert clock.clock.sec * 10**9 + clock.clock.nanosec == t
        assert labels == info['true_phase']
        js = next(m.msg for m in msgs if m.topic == 'joint_states')
        assert list(js.name) == H.all_joint_names()
        assert len(js.position) == len(js.velocity) == len(js.effort) == 44
        ft = next(m.msg for m in msgs if m.topic == 'finger_torques')
        assert len(ft.name) == len(ft.effort) == 30
        cmds = [m.msg for m in msgs if m.topic == 'command']
        assert list(cmds[0].name) == (['push_dx', 'push_dy'] if 'push' in bag.name
                                      else ['synergy_delta', 'wrist_rotation'])
        assert np.allclose(cmds[-1].position, 0.0)           # the robot holds at the end
        pose = next(m.msg for m in msgs if m.topic == 'marker_pose')
        assert pose.header.frame_id == 'world'


def test_same_seed_gives_byte_identical_bags(dataset, tmp_path):
    _, push, mill = dataset
    # the same episodes again, in another order and in worker processes
    again_mill = write_dataset(tmp_path, 'mill', 2, seed=5, workers=2)
    again_push = write_dataset(tmp_path, 'push', 1, seed=5, first_index=1, workers=1)
    for a, b in ((push[1], again_push[0]), (mill[0], again_mill[0]), (mill[1], again_mill[1])):
        assert raw_messages(a) == raw_messages(b), a.name
        ia = json.loads((a / 'episode_info.json').read_text())
        ib = json.loads((b / 'episode_info.json').read_text())
        assert ia == ib
    other = write_dataset(tmp_path / 'other', 'push', 1, seed=6, workers=1)
    assert raw_messages(other[0]) != raw_messages(push[0])


def test_episode_info_records_seed_and_randomization(dataset):
    _, push, mill = dataset
    info = json.loads((push[1] / 'episode_info.json').read_text())
    assert info['seed'] == 5 and info['episode'] == 1 and info['task'] == 'push'
    assert {'box_mass', 'box_friction', 'gap', 'hand_start_x'} <= set(info['params'])
    assert info['phase_names'] == ['free', 'stiction', 'sliding']
    info = json.loads((mill[0] / 'episode_info.json').read_text())
    assert {'cap_friction', 'cap_lateral_friction', 'finger_stiffness'} <= set(info['params'])


def test_mill_spec_eigengrasp_is_the_hand_synergy():
    spec = yaml.safe_load(MILL_SPEC.read_text())
    assert spec['projections']['eigengrasp'] == H.eigengrasp('right')


def _episodes(bag, spec):
    try:
        from star_ros.assembler import trajectories_from_bag
    except ImportError:          # pragma: no cover - the shared assembler is not there
        pytest.skip('star_ros.assembler not available')
    return trajectories_from_bag(bag, spec)


def test_push_bags_give_the_papers_state_vectors(dataset):
    _, push, _ = dataset
    for bag in push:
        info = json.loads((bag / 'episode_info.json').read_text())
        (ep,) = _episodes(bag, PUSH_SPEC)
        assert ep.states.shape == (31, 6) and ep.actions.shape == (30, 2)
        assert list(ep.labels) == info['true_phase']
        np.testing.assert_allclose(ep.actions, [[0.01, 0.0]] * 30)
        d = np.diff(ep.states, axis=0)
        # phase-wise B a (A = identity): free -> hand & set-point move, stiction -> only the
        # set-point moves, sliding -> everything moves together
        lab = ep.labels
        mean = {k: d[lab == k][1:].mean(axis=0) for k in (0, 1, 2)}
        np.testing.assert_allclose(mean[0][[0, 2, 4]], [0.01, 0.01, 0.0], atol=0.0035)
        np.testing.assert_allclose(mean[1][[0, 2, 4]], [0.0, 0.01, 0.0], atol=0.003)
        np.testing.assert_allclose(mean[2][[0, 2, 4]], [0.01, 0.01, 0.01], atol=0.002)


def test_mill_bags_give_the_papers_state_vectors(dataset):
    _, _, mill = dataset
    for bag in mill:
        info = json.loads((bag / 'episode_info.json').read_text())
        (ep,) = _episodes(bag, MILL_SPEC)
        T = info['n_transitions']
        assert ep.states.shape == (T + 1, 5) and ep.actions.shape == (T, 2)
        assert list(ep.labels) == info['true_phase']
        yaw_d, sig_d, sig, tau, mill_angle = ep.states.T
        # the desired synergy and wrist yaw integrate the actions
        np.testing.assert_allclose(np.diff(sig_d), ep.actions[:, 0], atol=1e-4)
        np.testing.assert_allclose(np.diff(yaw_d), ep.actions[:, 1], atol=1e-4)
        lab = ep.labels
        # open: the fingers follow the set-point, no torque; firm: torque high
        assert np.all(np.abs(sig - sig_d)[:-1][lab == 0] < 0.15)
        assert tau[:-1][lab == 2].mean() > 3 * max(abs(tau[:-1][lab == 0]).mean(), 0.02)
        # the mill turns only in the firm phase
        dm = np.diff(mill_angle)
        twist = np.abs(ep.actions[:, 1]) > 0
        assert np.all(np.abs(dm[lab < 2]) < 0.04)
        if np.any(twist & (lab == 2)):
            assert np.abs(dm[twist & (lab == 2)]).max() > 0.05


def test_cli_dataset_mode_without_rclpy(tmp_path):
    out = tmp_path / 'ds'
    code = ('import sys; from star_ros.nodes.sim import main; '
            f'rc = main(["sim", "--dataset", {str(out)!r}, "--task", "push", "--episodes", "1", '
            '"--seed", "3", "--storage", "mcap"]); '
            'assert "rclpy" not in sys.modules, "rclpy imported"; sys.exit(rc)')
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert 'wrote 1 push episode bag' in r.stdout
    meta = yaml.safe_load((out / 'push_000' / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['storage_identifier'] == 'mcap'
    assert bagstore.bag_topics(out / 'push_000')['/true_phase'][1] == 30


def test_sim_yaml_matches_the_parameter_table():
    from star_ros.nodes import sim
    from star_ros.nodes.runtime import render_yaml
    assert (REPO / 'config' / 'sim.yaml').read_text() == render_yaml('sim', sim.PARAMS, sim.INTRO)
    names = [p.name for p in sim.PARAMS]
    assert {'task', 'controller', 'real_time_factor', 'seed'} <= set(names)
    assert all(p.description for p in sim.PARAMS)
