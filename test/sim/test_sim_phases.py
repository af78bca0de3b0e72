"""The simulator's ground-truth phases appear in order in every randomized episode, and the
physics behind them is the paper's (Section IV): free motion / stiction / sliding for the push,
open / contact / firm grasp (and back) for the pepper mill."""
import itertools

import numpy as np
import pytest

from star_ros.sim import hand as H
from star_ros.sim.dataset import episode_rng, get_task, run_episode

PUSH_EPISODES = range(8)
MILL_EPISODES = range(8)


def runs(phases):
    return [k for k, _ in itertools.groupby(phases)]


@pytest.fixture(scope='module')
def push_records():
    task = get_task('push')
    return [run_episode(task, episode_rng(7, i)) for i in PUSH_EPISODES]


@pytest.fixture(scope='module')
def mill_records():
    task = get_task('mill')
    return [run_episode(task, episode_rng(7, i)) for i in MILL_EPISODES]


def push_states(rec, true=True):
    """(T+1, 6): hand xy, desired xy, box xy (config/push.yaml); noise-free if ``true``."""
    return np.array([[*(o.hand_pose_true if true else o.hand_pose)[0][:2],
                      *o.desired_hand_pose[0][:2],
                      *(o.marker_pose_true if true else o.marker_pose)[0][:2]]
                     for o in rec.observations])


def test_hand_model_has_44_joints_and_unit_eigengrasp():
    names = H.all_joint_names()
    assert len(names) == 44 == len(set(names))
    assert names[:7] == [f'left_iiwa_joint_{i}' for i in range(1, 8)]
    assert 'right_little_joint_3' in names
    w = np.array(list(H.eigengrasp().values()))
    assert len(w) == 15 and abs(np.linalg.norm(w) - 1) < 1e-5


def test_push_phases_free_stiction_sliding_in_every_episode(push_records):
    for rec in push_records:
        assert len(rec.phases) == 30 and len(rec.observations) == 31
        assert runs(rec.phases) == [0, 1, 2], rec.phases
        n_stiction = rec.phases.count(1)
        assert 3 <= n_stiction <= 12, rec.phases      # stiction clearly visible


def test_push_state_vector_shows_the_phases(push_records):
    for rec in push_records:
        s = push_states(rec)
        d = np.diff(s, axis=0)
        ph = np.array(rec.phases)
        # the set-point advances 1 cm per step along x in every phase
        np.testing.assert_allclose(d[:, 2], 0.01, atol=1e-9)
        np.testing.assert_allclose(d[:, 3], 0.0, atol=1e-9)
        # box still in free motion and stiction, moving with the hand while sliding
        assert np.all(np.abs(d[ph < 2, 4]) < 0.005)
        slide = np.where(ph == 2)[0][2:]          # after the break-away transient
        assert np.all(np.abs(d[slide, 4] - 0.01) < 0.003), d[slide, 4]
        assert np.all(np.abs(d[slide, 0] - d[slide, 4]) < 0.003)
        # stiction: the hand stands still and lags the set-point more and more
        stick = np.where(ph == 1)[0][1:-1]
        assert np.all(np.abs(d[stick, 0]) < 0.003), d[stick, 0]
        lag = s[:, 2] - s[:, 0]
        assert np.all(np.diff(lag[stick]) > 0.006)
        # free motion (once under way): the hand follows the set-point
        free = np.where(ph == 0)[0]
        free = free[free >= 3]
        assert np.all(np.abs(d[free, 0] - 0.01) < 0.003), d[free, 0]
        # the hand stays on the push line, the box does not spin off it
        assert np.all(np.abs(s[:, 1] - s[0, 1]) < 0.005)
        assert np.all(np.abs(s[:, 5] - s[0, 5]) < 0.01)


def test_push_measurements_are_noisy_like_the_sensors(push_records):
    rec = push_records[0]
    noisy, true = push_states(rec, true=False), push_states(rec)
    err = noisy - true
    assert 0.0005 < err[:, 4:].std() < 0.003          # the box tracker (Kinect-like)
    assert err[:, :2].std() < 0.001 and np.all(err[:, 2:4] == 0)   # set-point exact


def test_push_episodes_are_randomized(push_records):
    masses = {round(r.info['box_mass'], 6) for r in push_records}
    gaps = {round(r.info['gap'], 6) for r in push_records}
    assert len(masses) == len(push_records) and len(gaps) == len(push_records)
    assert len({tuple(r.phases) for r in push_records}) > 1


def test_mill_phases_open_contact_firm_release_in_every_episode(mill_records):
    for rec in mill_records:
        assert runs(rec.phases) == [0, 1, 2, 1, 0], rec.phases


def test_mill_cap_turns_only_in_firm_grasp(mill_records):
    eig = H.eigengrasp_vector('right')
    firm_ratio, loose_ratio = [], []
    for rec in mill_records:
        for k, (ph, a, info) in enumerate(zip(rec.phases, rec.actions, rec.step_info)):
            if abs(a[1]) < 1e-9 or abs(info['hand_turned']) < 0.03:
                continue
            r = info['cap_turned'] / info['hand_turned']
            (firm_ratio if ph == 2 else loose_ratio).append(r)
        # synergy torque: ~0 when open, rising while closing on the cap
        tau = np.array([eig @ o.finger_torque[15:] for o in rec.observations])
        ph = np.array(rec.phases)
        assert np.all(np.abs(tau[:-1][ph == 0]) < 0.12)
        assert tau[:-1][ph == 2].max() > 0.8
    assert len(firm_ratio) >= 10 and len(loose_ratio) >= 5
    # with a firm grasp the cap rotates with the hand (after the first step of a twist the
    # static grip takes up the slack); open or only touching, it (almost) does not
    assert np.median(firm_ratio) > 0.7, firm_ratio
    assert np.max(np.abs(loose_ratio)) < 0.25, loose_ratio


def test_mill_episodes_vary_in_length_and_grip(mill_records):
    lengths = {len(r.phases) for r in mill_records}
    assert len(lengths) >= 3
    eig = H.eigengrasp_vector('right')
    grips = [max(eig @ o.finger_torque[15:] for o in r.observations) for r in mill_records]
    assert max(grips) - min(grips) > 0.1


def test_push_friction_drops_to_kinetic_once_the_box_slides():
    """pybullet has one Coulomb coefficient; the task switches the box to its kinetic
    coefficient while it slides and back to the static one at rest (the breakaway)."""
    import pybullet as p
    task = get_task('push')
    rec = run_episode(task, episode_rng(7, 0))
    static, kinetic = rec.info['box_friction'], rec.info['kinetic_friction']
    assert 0.75 * static - 1e-12 <= kinetic <= 0.9 * static + 1e-12
    friction = lambda: p.getDynamicsInfo(task.box, -1, physicsClientId=task.scene.cid)[1]  # noqa: E731
    assert rec.phases[-1] == 2 and task.sliding
    assert friction() == pytest.approx(kinetic)        # the episode ends sliding
    for _ in range(10):            # the set-point stops: the box comes to rest, static again
        task.apply((0.0, 0.0))
    assert not task.sliding and friction() == pytest.approx(static)
    task.reset(episode_rng(7, 1))
    assert not task.sliding and friction() == pytest.approx(task.friction[0])
