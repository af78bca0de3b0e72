"""The Fetch study's pieces that need no simulator: forecasts from the filtered posterior and
the report section."""
from types import SimpleNamespace

import numpy as np

from star_ros.demo.fetch_study import forecast_errors
from star_ros.demo.report_fetch import fetch_section
from star_ros.model import StarModel, synthetic


def _episodes(trajs):
    return [SimpleNamespace(states=s, actions=a) for s, a in trajs]


def test_forecast_error_grows_with_the_horizon_and_vanishes_without_noise():
    truth = synthetic.make_params(n=3, m=2, K=2, rng=5, noise=1e-2)
    trajs, _ = synthetic.sample_dataset(truth, n_seq=4, T=40, rng=6)
    model = StarModel.from_params(truth, state_names=['a', 'b', 'c'])
    err = forecast_errors(model, _episodes(trajs), [0, 1], np.random.default_rng(0))
    assert err.shape == (11,) and err[0] == 0.0
    assert np.all(np.diff(err[1:]) > -0.1 * err[1:-1]) and err[10] > 2 * err[1] > 0
    # one phase (no future switch to guess), no noise: the forecast is the recording
    one = synthetic.make_params(n=3, m=2, K=1, rng=5, noise=1e-2)
    quiet = one.replace(Sigma=one.Sigma * 1e-12)
    noiseless, _ = synthetic.sample_dataset(quiet, n_seq=2, T=40, rng=7)
    still = forecast_errors(StarModel.from_params(quiet), _episodes(noiseless), [0, 1],
                            np.random.default_rng(0))
    assert still.max() < 1e-4 * err[10]


def test_report_section_states_each_target_per_seed():
    row = {'strict': 0.95, 'tolerant': 0.99, 'forecast_mm': list(np.linspace(0, 5, 11)),
           'implausible': []}
    worse = {**row, 'strict': 0.8, 'forecast_mm': list(np.linspace(0, 6, 11))}
    seed = {'seed': 0, 'n_train': 16, 'n_test': 8, 'true_phases': 2,
            'k_selection': {'chosen': 3, 'bic_choice': 4, 'rule': 'loglik',
                            'by_rule': {'loglik': 3, 'forecast': 2}},
            'models': {'star_K3': row, 'arhmm_K3': worse, 'star_K2': row, 'arhmm_K2': worse}}
    text = '\n'.join(fetch_section({'seeds': [seed], 'seconds': 10.0}))
    assert 'K chosen 3 vs 2 true phases (not met)' in text
    assert 'STAR strict segmentation at the chosen K 0.950 (met)' in text
    assert '5.00 mm vs ARHMM 6.00 mm (met)' in text
    assert '| 0 | 3 (4) / 2 | star_K2 | 0.950 / 0.990 |' in text
    assert '| seed | true K | loglik | forecast | BIC |' in text and '| 0 | 2 | 3 | 2 | 4 |' in text
    assert "K by the rule 'loglik'" in text
    assert 'Skipped: no mujoco' in '\n'.join(fetch_section({'skipped': 'no mujoco'}))
