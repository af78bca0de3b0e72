"""The main job, reduced: simulate -> bags -> STAR and ARHMM -> evaluation -> live -> report.

Asserts the paper's qualitative results on the simulator, with stated bounds:
- STAR predicts the pushing trials better than the ARHMM (end-of-trajectory RMS error of the
  box position; the paper: 3.85 cm vs 11.19 cm);
- STAR segments the test trials against the simulator's ground truth with accuracy >= 0.85;
- in the pepper-mill task the phase that couples wrist rotation to the mill angle holds most
  of the samples in which the mill turned (the paper: 91 %; bound here: >= 0.7);
- the live estimator node, fed by the sim node over DDS, reproduces the offline filter.
"""
import json

import numpy as np
import pytest

from star_ros.demo.pipeline import DemoConfig, Progress, run

pytestmark = [pytest.mark.slow, pytest.mark.dds]


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo')
    results = run(out, DemoConfig.quick(), Progress(enabled=True))
    return out, results


def test_star_predicts_pushing_better_than_arhmm(demo):
    _, results = demo
    final = results['push']['final_rms']
    assert final['STAR']['box'] < final['ARHMM']['box']
    errors = results['push']['errors']
    # errors grow with the horizon for both models (accumulation), starting from zero
    for model in ('STAR', 'ARHMM'):
        rms = errors[model].rms('box')
        assert rms[0] == pytest.approx(0.0, abs=1e-12)
        assert rms[-1] > rms[1]


def test_star_segments_the_pushing_phases(demo):
    _, results = demo
    assert results['push']['segmentation']['STAR']['test'] >= 0.85


def test_phase_count_study_reports_every_k(demo):
    _, results = demo
    study = results['push']['phase_count']
    assert [row['n_phases'] for row in study['rows']] == [2, 3, 4]
    assert study['chosen'] in (2, 3, 4)
    for row in study['rows']:
        assert np.isfinite(row['cv_loglik']) and np.isfinite(row['bic'])


def test_mill_turning_phase_holds_the_turned_samples(demo):
    _, results = demo
    turning = results['mill']['turning']
    assert turning['turned_samples'] > 0
    assert turning['fraction_in_turning_phase'] >= 0.7


def test_live_estimator_matches_offline_filter(demo):
    _, results = demo
    live = results['live']
    assert live['n_steps'] >= 20
    assert live['max_abs_diff_to_offline'] < 1e-6
    assert live['online_accuracy'] >= 0.7


def test_report_directory_is_complete(demo):
    out, results = demo
    for name in ('report.md', 'summary.json', 'push_prediction_errors.png',
                 'push_posterior_star.png', 'push_phase_count.png', 'mill_posterior.png',
                 'live_posterior.png', 'models/push_star.npz', 'models/push_arhmm.npz',
                 'models/mill_star.npz'):
        assert (out / name).is_file(), name
    summary = json.loads((out / 'summary.json').read_text())
    star = summary['push']['end_rms_cm']['STAR']['box']
    assert f'{star:.2f} cm' in (out / 'report.md').read_text()
    assert any((out / 'bags').rglob('metadata.yaml'))
