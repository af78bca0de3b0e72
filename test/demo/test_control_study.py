"""The control study of the demo, reduced: pushing only, two held-out goals."""
import json

import numpy as np
import pytest

from star_ros.demo.control_study import CONTROLLERS, ControlStudyConfig, goals, run_control_study
from star_ros.demo.pipeline import Progress

pytestmark = pytest.mark.slow


def test_goals_are_outside_the_training_data_and_reproducible():
    push = goals('push', 50, 0)
    assert push == goals('push', 50, 0) and min(push) >= 0.05 and max(push) <= 0.15
    mill = np.array(goals('mill', 50, 0))
    assert np.all((np.abs(mill) >= 0.3) & (np.abs(mill) <= 0.8))
    assert (mill > 0).any() and (mill < 0).any()


def test_push_study_writes_its_table_and_mpc_beats_the_scripted_policy(tmp_path):
    cfg = ControlStudyConfig.quick(push_episodes=2, restarts=1, tasks=('push',))
    res = run_control_study(tmp_path, cfg, Progress(enabled=False))
    table = json.loads((tmp_path / 'control_summary.json').read_text())
    assert set(table) == {'push'} and set(table['push']) == set(CONTROLLERS)
    assert (tmp_path / 'control_push_episode.png').stat().st_size > 10_000
    md = (tmp_path / 'control.md').read_text()
    assert md.count('| push |') == 3
    outcomes = res['push']['outcomes']
    for name in CONTROLLERS:
        assert [o.episode for o in outcomes[name]] == [0, 1]
        assert all(len(o.actions) == cfg.push_steps for o in outcomes[name])
    # same simulator episodes for every controller: the same first state
    np.testing.assert_array_equal(outcomes['STAR-MPC'][0].states[0], outcomes['scripted'][0].states[0])
    assert table['push']['STAR-MPC']['final_error_mean'] < table['push']['scripted']['final_error_mean']
    assert table['push']['STAR-MPC']['plan_ms_median'] > 0
