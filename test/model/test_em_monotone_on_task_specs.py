"""EM is monotone on the shipped task specs with every dynamics option.

The sim bags of the shipped specs (config/push.yaml, config/mill.yaml, written by
``star_ros.sim.dataset`` as the demo does) are trained with STAR and the ARHMM, full and B-only
dynamics, with and without the offset; the safety net (``monitor_.decreased``: the penalized
objective fell, so the previous parameters were kept) must never fire, no warning is raised
and the objective history never decreases.  Before the fix, push with an offset decreased at
iteration 1-2: the constant push actions, centred, were round-off that the regression fitted.
"""
import warnings

import numpy as np
import pytest

from star_ros.model import StarModel

pytest.importorskip('pybullet')

TASKS = {'push': (10, 0), 'mill': (15, 2000)}   # (episodes, seed) as the demo's quick run
OPTIONS = [('full', True), ('full', False), ('b_only', False), ('b_only', True)]


@pytest.fixture(scope='module')
def shipped_data(tmp_path_factory):
    from star_ros.assembler import trajectories_from_bags
    from star_ros.sim.dataset import write_dataset
    from star_ros.taskspec import load_task_spec
    out = {}
    for task, (n, seed) in TASKS.items():
        bags = write_dataset(tmp_path_factory.mktemp(task), task, n, seed=seed)
        spec = load_task_spec(f'config/{task}.yaml')
        episodes = trajectories_from_bags(bags, spec)
        out[task] = (spec, [(e.states, e.actions) for e in episodes])
    return out


@pytest.mark.parametrize('task', sorted(TASKS))
@pytest.mark.parametrize('transitions', ['star', 'arhmm'])
@pytest.mark.parametrize('dynamics,offset', OPTIONS)
def test_em_never_decreases_on_shipped_specs(shipped_data, task, transitions, dynamics, offset):
    spec, trajs = shipped_data[task]
    for seed in (0, 1):
        model = StarModel(spec.model.get('n_phases', 3), transitions=transitions,
                          dynamics=dynamics, offset=offset, features=spec.feature_spec(),
                          random_state=seed, max_iter=60)
        with warnings.catch_warnings():
            warnings.simplefilter('error')          # the net's warning, or any numpy warning
            model.fit(trajs)
        mon = model.monitor_
        assert not mon.decreased, (task, transitions, dynamics, offset, seed)
        obj = np.array(mon.objective_history)
        assert obj.size >= 2
        gains = np.diff(obj)
        assert gains.min() >= -1e-9 * np.abs(obj).max(), gains.min()
        # converged or ran out of iterations -- never stopped by the net
        assert mon.converged or mon.n_iter == 60


def test_constant_regressor_is_not_fitted_beside_the_offset(shipped_data):
    """push_dx is 0.01 in every step and push_dy 0: with an offset their coefficients are not
    identifiable; they must stay 0 instead of fitting round-off (they were ~7e13)."""
    spec, trajs = shipped_data['push']
    acts = np.concatenate([a for _, a in trajs])
    assert np.ptp(acts, axis=0).max() < 1e-12            # the premise: constant actions
    model = StarModel(3, transitions='arhmm', dynamics='full', offset=True,
                      features=spec.feature_spec(), random_state=0).fit(trajs)
    assert np.abs(model.params_.B).max() == 0.0
