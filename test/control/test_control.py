"""star_ros.control without ROS: control spec parsing, rollouts, the CEM planner, the state
assembler and a closed-loop episode against the headless simulator."""
import numpy as np
import pytest

from star_ros.control import (ControlSpecError, ModelRollout, PhaseController, PhaseMPC,
                              load_control_spec, rollout_naive, state_only_spec)
from star_ros.model import StarParams
from star_ros.taskspec import load_task_spec


def push_spec():
    return load_task_spec('push')


def toy_params(kind='star'):
    """1-d state x, 1-d action: phase 0 'stuck' (x does not move), phase 1 'moving'
    (x += a); STAR leaves 'stuck' once x > 0.5, the ARHMM switches at a fixed rate."""
    A = np.ones((2, 1, 1))
    B = np.array([[[0.0]], [[1.0]]])
    Sigma = np.full((2, 1, 1), 1e-4)
    if kind == 'star':
        W = np.zeros((2, 2, 2))
        W[0, 1] = [100.0, -50.0]       # logit of stuck -> moving: 100 x - 50
        W[1, 1] = [0.0, 10.0]           # moving stays moving
        return StarParams.create(A=A, B=B, Sigma=Sigma, W=W, W0=np.zeros((2, 2)))
    P = np.array([[0.9, 0.1], [0.0, 1.0]])
    return StarParams.create(A=A, B=B, Sigma=Sigma, P=P, pi=np.array([1.0, 0.0]))


def toy_task_spec():
    return load_task_spec({
        'task': 'toy', 'step': {'trigger': 'cmd'},
        'topics': {'pose': {'type': 'geometry_msgs/msg/PoseStamped'},
                   'cmd': {'type': 'sensor_msgs/msg/JointState'}},
        'state': [{'name': 'x', 'topic': 'pose', 'field': 'position.x'}],
        'action': [{'name': 'u', 'topic': 'cmd', 'field': 'position', 'joint': 'u'}],
        'features': [{'state': 'x'}, 'bias'],
        'model': {'n_phases': 2, 'phase_names': ['stuck', 'moving']}})


TOY_CONTROL = {'goal': {'type': 'std_msgs/msg/Float64', 'dims': {'x': 'data'},
                        'tolerance': {'x': 0.05}},
               'action_bounds': {'u': [-0.2, 0.2]}, 'terminal_weight': 2.0,
               'constraints': [{'name': 'slow_while_stuck', 'in_phases': ['stuck'],
                                'action': 'u', 'max_abs': 0.1, 'weight': 500.0}],
               'horizon': 8, 'samples': 200, 'iterations': 4}


# -- control spec ---------------------------------------------------------------------------

def test_a_spec_without_control_takes_the_shipped_section_of_its_task():
    raw = {k: v for k, v in load_task_spec('push').raw.items() if k != 'control'}
    cs = load_control_spec(load_task_spec(raw))          # e.g. the copy in an older model file
    assert cs.source.endswith('config/push.yaml') and cs.constraints[0].name == 'stiction_force_limit'
    with pytest.raises(ControlSpecError, match="no shipped task spec named 'other'"):
        load_control_spec(load_task_spec(dict(raw, task='other')))


def test_shipped_control_sections_parse_against_the_task_specs():
    for task in ('push', 'mill'):
        ts = load_task_spec(task)
        cs = load_control_spec(ts)
        assert cs.source == ts.source and ts.source.endswith(f'config/{task}.yaml')
        assert len(cs.action_lo) == ts.n_action and np.all(cs.action_lo <= cs.action_hi)
        assert cs.constraints
    push = load_control_spec(push_spec())
    con = push.constraints[0]
    assert push.goal_dims == (4,) and con.phases == (1,) and con.index == (2, 0)
    np.testing.assert_array_equal(push.nominal_action, [0.01, 0.0])
    mill = load_control_spec(load_task_spec('mill'))
    assert mill.relative and mill.constraints[0].phases == (0, 1)   # unless firm_grasp
    assert mill.phase_goal == 2


@pytest.mark.parametrize('change, key', [
    ({'weights': {'nope': 1.0}}, 'control.weights.nope'),
    ({'action_bounds': {'push_dx': [0.1, 0.0], 'push_dy': [0, 0]}}, 'control.action_bounds.push_dx'),
    ({'action_bounds': {'push_dx': [0.0, 0.1]}}, 'control.action_bounds'),
    ({'goal': {'dims': {'box_x': 'position.w'}}}, 'control.goal.dims.box_x'),
    ({'constraints': [{'in_phases': ['flying'], 'state': 'box_x', 'max': 1}]},
     'control.constraints[0].phases'),
    ({'constraints': [{'in_phases': ['free'], 'state': 'box_x'}]}, 'control.constraints[0]'),
    ({'horizon': 0}, 'control.horizon'),
    ({'nominal_action': {'push_dx': 0.5}}, 'control.nominal_action.push_dx'),
    ({'bogus': 1}, 'control.bogus'),
])
def test_bad_control_sections_name_the_key(change, key):
    section = dict(load_task_spec('push').raw['control'], **change)
    with pytest.raises(ControlSpecError) as err:
        load_control_spec(push_spec(), section)
    assert key in str(err.value)


def test_control_section_from_the_task_spec_raw_dict_and_from_a_file(tmp_path):
    ts = push_spec()
    section = dict(load_task_spec('push').raw['control'], horizon=3)
    raw = dict(ts.raw, control=section)
    ts2 = ts.__class__(**{**ts.__dict__, 'raw': raw})
    assert load_control_spec(ts2).planner['horizon'] == 3
    f = tmp_path / 'c.yaml'
    import yaml
    f.write_text(yaml.safe_dump({'control': dict(section, horizon=5)}))
    assert load_control_spec(ts, str(f)).planner['horizon'] == 5
    f.write_text('weights: {}\n')
    with pytest.raises(ControlSpecError, match='no top-level control'):
        load_control_spec(ts, str(f))


# -- rollouts -------------------------------------------------------------------------------

@pytest.mark.parametrize('kind', ['star', 'arhmm'])
def test_vectorized_mixture_rollout_equals_the_naive_loop(kind):
    rng = np.random.default_rng(0)
    from star_ros.model.synthetic import make_params
    p = make_params(n=4, m=2, K=3, kind=kind, rng=3)
    assert p.kind == kind
    actions = rng.normal(size=(7, 5, 2))
    s0, b0 = rng.normal(size=4), np.array([0.2, 0.5, 0.3])
    fast = ModelRollout(p).mixture(s0, b0, actions)
    slow = rollout_naive(p, s0, b0, actions)
    np.testing.assert_allclose(fast[0], slow[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fast[1], slow[1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fast[1].sum(-1), 1.0)


def test_star_rollout_switches_by_state_arhmm_by_rate():
    actions = np.full((1, 10, 1), 0.2)
    star = ModelRollout(toy_params('star'))
    # stuck: x never moves, so STAR never leaves 'stuck' from x = 0 ...
    _, ph = star.mixture([0.0], [1.0, 0.0], actions)
    assert ph[0, -1, 0] > 0.99
    # ... but from x = 0.6 it switches at once and then moves with the action
    st, ph = star.mixture([0.6], [1.0, 0.0], actions)
    assert ph[0, 1, 1] > 0.99 and st[0, -1, 0] == pytest.approx(0.6 + 9 * 0.2, abs=1e-3)
    # the ARHMM leaves 'stuck' at its rate whatever the state
    _, ph = ModelRollout(toy_params('arhmm')).mixture([0.0], [1.0, 0.0], actions)
    np.testing.assert_allclose(ph[0, :, 0], 0.9 ** np.arange(10))


def test_sampled_phase_paths_average_to_the_mixture_for_the_arhmm():
    m = ModelRollout(toy_params('arhmm'))
    actions = np.full((20000, 6, 1), 0.1)
    _, ph = m.sampled([0.0], [1.0, 0.0], actions, np.random.default_rng(1))
    assert set(np.unique(ph)) == {0.0, 1.0}
    np.testing.assert_allclose(ph.mean(0)[:, 0], 0.9 ** np.arange(6), atol=0.01)


# -- planner --------------------------------------------------------------------------------

def toy_mpc(kind='star', **kw):
    cs = load_control_spec(toy_task_spec(), TOY_CONTROL)
    return PhaseMPC(toy_params(kind), cs, seed=0, **kw), cs


def test_mpc_reaches_the_goal_and_keeps_the_phase_constraint():
    """From x = 0.6 ('moving' for STAR): full speed to the goal, stop there."""
    mpc, cs = toy_mpc()
    x, b = 0.6, np.array([0.0, 1.0])
    for _ in range(12):
        plan = mpc.plan([x], b, [1.5])
        assert cs.action_lo[0] <= plan.actions[0, 0] <= cs.action_hi[0]
        x += plan.actions[0, 0]
    assert abs(x - 1.5) < 0.05
    assert plan.phase_probabilities.shape == (8, 2) and plan.state_means.shape == (8, 1)


def test_mpc_respects_the_stiction_limit_in_expectation():
    """In 'stuck' (x < 0.5 for STAR the phase does not change) pushing harder than 0.1 only
    costs: the plan keeps |u| <= 0.1 while p(stuck) is high."""
    mpc, _ = toy_mpc()
    plan = mpc.plan([0.0], [1.0, 0.0], [1.5])
    assert np.all(np.abs(plan.actions[:, 0]) <= 0.1 + 1e-9)
    assert plan.expected_violations == pytest.approx(0.0, abs=1e-9)
    # a plan that ignores the limit is scored with the violations it would cause
    cost, viol = mpc.cost(*mpc.model.mixture([0.0], [1.0, 0.0], np.full((1, 8, 1), 0.2)),
                          np.full((1, 8, 1), 0.2), np.array([1.5]))
    assert viol[0] == pytest.approx(8.0) and cost[0] > plan.cost


def test_sampled_rollout_planner_also_reaches_the_goal():
    mpc, _ = toy_mpc(rollout='sampled', particles=4)
    x = 0.6
    for _ in range(12):
        x += mpc.plan([x], [0.0, 1.0], [1.5]).actions[0, 0]
    assert abs(x - 1.5) < 0.06


def test_controller_holds_without_a_goal_and_plans_with_one():
    cs = load_control_spec(toy_task_spec(), TOY_CONTROL)
    ctl = PhaseController(toy_params(), cs, seed=0)
    dec = ctl.step([0.6], new_episode=True)
    assert dec.plan is None and dec.action[0] == 0.0
    ctl.set_goal([1.0])
    dec = ctl.step([0.6])
    assert dec.plan is not None and dec.action[0] > 0.05
    np.testing.assert_allclose(dec.phase_posterior.sum(), 1.0)
    with pytest.raises(ValueError, match='finite'):
        ctl.set_goal([float('nan')])
    with pytest.raises(ValueError):
        ctl.step([float('nan')])


def test_state_only_spec_assembles_the_state_without_the_action():
    from star_ros.assembler import Assembler
    from star_ros.sim.messages import MessageFactory
    ts = push_spec()
    raw = state_only_spec(ts)
    assert raw['step']['trigger'] == 'hand_pose' and 'command' not in raw['topics']
    asm = Assembler(raw)
    f = MessageFactory.rosbags()
    pose = lambda t, x: f.pose(t, ((x, -0.4, 0.1), (0, 0, 0, 1)))  # noqa: E731
    steps = []
    for k in range(2):
        t = 10**9 + k * 10**8
        for topic, x in (('hand_pose', 0.4), ('desired_hand_pose', 0.42), ('marker_pose', 0.55)):
            steps += asm.push(topic, 0, pose(t, x + k))
    assert len(steps) == 2 and steps[0].new_episode and not steps[1].new_episode
    np.testing.assert_allclose(steps[1].state, [1.4, -0.4, 1.42, -0.4, 1.55, -0.4])


# -- closed loop against the headless simulator --------------------------------------------

@pytest.mark.slow
def test_closed_loop_push_beats_the_scripted_policy(tmp_path):
    from control_fixtures import train_models
    from star_ros.control.closed_loop import run_episode
    from star_ros.model import load_model
    from star_ros.sim.dataset import episode_rng, get_task
    paths = train_models(tmp_path, 'push', n_train=6)
    model = load_model(paths['star'])
    ts = push_spec()
    cs = load_control_spec(ts, phase_names=model.phase_names)
    errors = {'mpc': [], 'scripted': []}
    for i in range(2):
        goal = get_task('push').reset(episode_rng(777, i))['box_start'][0] + 0.07
        mpc = run_episode('push', ts, cs, 777, i, [goal], PhaseController(model.params_, cs),
                          max_steps=30)
        scripted = run_episode('push', ts, cs, 777, i, [goal], None, max_steps=30)
        assert len(mpc.actions) == 30 and len(mpc.true_phases) == 30
        errors['mpc'].append(mpc.final_error)
        errors['scripted'].append(scripted.final_error)
        assert set(mpc.violations) == {'stiction_force_limit'}
    assert max(errors['mpc']) < 0.03 and np.mean(errors['mpc']) < np.mean(errors['scripted'])
