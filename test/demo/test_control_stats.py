"""Pooled control figures: intervals and paired tests against values computed by hand."""
from types import SimpleNamespace

import numpy as np
import pytest

from star_ros.demo.control_stats import (episode_record, exact_binomial_p, mcnemar, pool_task,
                                         sign_test, wilson)


def test_wilson_interval_matches_the_textbook_values():
    lo, hi = wilson(25, 40)          # 0.625: Wilson 95 % (0.470, 0.759)
    assert lo == pytest.approx(0.4702, abs=1e-3) and hi == pytest.approx(0.7587, abs=1e-3)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-3)


def test_exact_binomial_and_mcnemar_count_only_discordant_pairs():
    assert exact_binomial_p(0, 5) == pytest.approx(2 / 32)
    assert exact_binomial_p(3, 6) == 1.0
    a = [True] * 8 + [False] * 2 + [True] * 5
    b = [False] * 8 + [True] * 2 + [True] * 5          # 8 a-only, 2 b-only, 5 concordant
    t = mcnemar(a, b)
    assert (t['a_only'], t['b_only']) == (8, 2)
    assert t['p'] == pytest.approx(2 * (1 + 10 + 45) / 1024)


def test_sign_test_ignores_ties():
    t = sign_test([1, 1, 1, 2, 5], [2, 2, 2, 2, 4])
    assert (t['a_lower'], t['a_higher'], t['ties']) == (3, 1, 1)
    assert t['p'] == pytest.approx(2 * 5 / 16)


def _outcome(i, success, err, steps_to_goal, n=10, viol=0):
    return SimpleNamespace(episode=i, success=success, final_error=err, steps_to_goal=steps_to_goal,
                           total_violations=viol, actions=np.zeros((n, 2)), plan_ms=[1.0])


def test_failures_count_as_the_episode_length_and_seeds_pool():
    fast_fail = episode_record(_outcome(0, False, 0.5, None), max_steps=10)
    assert fast_fail['steps'] == 10
    per_seed = {
        0: {'STAR-MPC': [episode_record(_outcome(0, True, 0.01, 3, viol=1), 10)],
            'scripted': [episode_record(_outcome(0, False, 0.3, None), 10)]},
        1: {'STAR-MPC': [episode_record(_outcome(0, True, 0.02, 5), 10)],
            'scripted': [episode_record(_outcome(0, True, 0.05, 2), 10)]}}
    pooled = pool_task(per_seed)
    star, scripted = pooled['controllers']['STAR-MPC'], pooled['controllers']['scripted']
    assert (star['successes'], star['episodes']) == (2, 2)
    assert star['steps_mean'] == 4.0 and scripted['steps_mean'] == 6.0   # (10 + 2) / 2
    assert star['violations_per_transition'] == pytest.approx(1 / 20)
    assert pooled['per_seed_success']['scripted'] == [0, 1]
    assert pooled['paired']['scripted']['success'] == {'a_only': 1, 'b_only': 0, 'p': 1.0}
    assert pooled['paired']['scripted']['final_error']['a_lower'] == 2
