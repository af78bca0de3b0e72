"""Keeping an EM start: near-equal objectives are ties, broken by the restart order."""
from types import SimpleNamespace

import pytest

from star_ros.demo.evaluation import many_to_one_accuracy
from star_ros.demo.restart_choice import best_start, tie_tolerance


def fitted(objective, n=1000, tol=1e-5):
    return SimpleNamespace(tol=tol, training_summary_={'objective': objective, 'n_transitions': n})


def test_objectives_within_the_stopping_tolerance_are_ties_for_the_first_start():
    models = [fitted(100.0), fitted(100.0 + 5e-3), fitted(99.0)]
    assert tie_tolerance(models[0]) == pytest.approx(1e-2)
    assert best_start(models) == 0                       # 5e-3 below EM's resolution: a tie
    # noise of 1e-9 either way cannot flip the choice
    assert best_start([fitted(100.0 + 1e-9), fitted(100.005)]) == 0
    assert best_start([fitted(100.0 - 1e-9), fitted(100.005)]) == 0


def test_a_clear_gain_wins():
    assert best_start([fitted(100.0), fitted(100.5), fitted(99.0)]) == 1
    assert best_start([fitted(100.0), fitted(100.005)], tolerance=0.0) == 1
    with pytest.raises(ValueError):
        best_start([])


def test_many_to_one_does_not_penalize_a_split_phase():
    true = [[0, 0, 1, 1, 1, 1, 2, 2]]
    split = [[0, 0, 1, 1, 3, 3, 2, 2]]                   # true phase 1 in two model phases
    assert many_to_one_accuracy(true, split) == 1.0
    assert many_to_one_accuracy(true, [[0, 0, 0, 1, 1, 1, 2, 2]]) == pytest.approx(7 / 8)
