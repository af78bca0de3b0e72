"""The main job, reduced (two seeds, fewer trials): simulate -> bags -> STAR and ARHMM ->
evaluation -> live -> report.

Asserts the paper's qualitative results on the simulator, with stated bounds, on every seed
unless said otherwise:
- over the seeds (median), STAR predicts the pushing trials better than the ARHMM with the
  shipped features (box end RMS error; the paper: 3.85 cm vs 11.19 cm), and the feature
  ablation is reported for every seed;
- STAR segments the pushing test trials with accuracy >= 0.85 (strict), and the ±1-step
  tolerant score is never below the strict one;
- the number of phases follows the declared one-standard-error rule, which rejects K = 2
  (one phase too few to hold free motion, stiction and sliding apart);
- on held-out mill episodes the firm-grasp phase holds most of the turned samples (paper 91 %;
  bound here >= 0.7, Viterbi and one step ahead);
- the live estimator node, fed by the sim node over DDS, reproduces the offline filter.
"""
import json

import numpy as np
import pytest

from star_ros.demo.evaluation import one_standard_error_choice, tolerant_accuracy
from star_ros.demo.pipeline import DemoConfig, Progress
from star_ros.demo.study import run

pytestmark = [pytest.mark.slow, pytest.mark.dds]


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo')
    results = run(out, DemoConfig.quick(), Progress(enabled=True))
    return out, results


def seeds(results):
    return [results['seeds'][s] for s in sorted(results['seeds'])]


def test_two_seeds_with_median_and_range(demo):
    _, results = demo
    assert sorted(results['seeds']) == [0, 1]
    ratio = results['headline']['push_box_ratio']
    assert ratio['values'] == [f['push']['ratio']['box'] for f in seeds(results)]
    assert ratio['min'] <= ratio['median'] <= ratio['max']


def test_star_predicts_pushing_better_than_arhmm(demo):
    _, results = demo
    # The claim is the median over the seeds: on a single seed EM's best-objective STAR start
    # can fold the first sliding steps into the free phase and predict the box no better than
    # the ARHMM (seed 3 of the full study, seed 1 of this quick one; see the README).
    ratio = results['headline']['push_box_ratio']
    assert ratio['median'] < 0.9, ratio
    ends = [f['push']['prediction'] for f in seeds(results)]
    assert (np.median([p['STAR']['box']['end_rms_cm'] for p in ends])
            < np.median([p['ARHMM']['box']['end_rms_cm'] for p in ends]))
    for f in seeds(results):
        pred = f['push']['prediction']
        for model in ('STAR', 'ARHMM'):
            rms = pred[model]['box']['rms_cm']
            assert rms[0] == pytest.approx(0.0, abs=1e-10)     # horizon 0 is the given state
            assert rms[-1] > rms[1]                             # errors accumulate
            assert pred[model]['box']['end_rms_cm'] == pytest.approx(rms[-1])
        ablation = f['push']['ablation']
        assert ablation['features'] == ['hand_x-desired_x', 'hand_y-desired_y', 'bias']
        assert np.isfinite(ablation['ratio']['box'])


def test_star_segments_the_pushing_phases(demo):
    _, results = demo
    for f in seeds(results):
        seg = f['push']['segmentation']['STAR']
        assert seg['test'] >= 0.85
        assert seg['test_tolerant'] >= seg['test']
        sens = f['push']['label_sensitivity']
        assert sens['resimulated_labels_match_bags']
        at_5mm = [r for r in sens['rows'] if r['threshold_mm'] == 5.0][0]
        assert at_5mm['STAR']['strict'] == pytest.approx(seg['test'])


def test_phase_count_follows_the_declared_rule(demo):
    _, results = demo
    for f in seeds(results):
        study = f['push']['phase_count']
        rows = {r['n_phases']: r for r in study['rows']}
        assert sorted(rows) == [2, 3, 4]
        for r in rows.values():
            assert np.isfinite(r['cv_loglik']) and np.isfinite(r['bic'])
        rule = one_standard_error_choice({k: r['cv_fold_loglik'] for k, r in rows.items()})
        assert study['chosen'] == rule['chosen']
        assert rows[2]['cv_shortfall'] > rows[2]['cv_shortfall_se']     # K = 2 is rejected
        assert study['chosen'] >= 3
        assert str(study['chosen']) in study['described']
        assert len(study['described'][str(study['chosen'])]) == study['chosen']


def test_one_standard_error_rule():
    folds = {2: [10.0, 11.0, 12.0], 3: [12.0, 13.0, 14.0], 4: [12.1, 13.0, 14.0]}
    assert one_standard_error_choice(folds)['chosen'] == 3       # 4 gains less than one SE
    folds[4] = [13.0, 14.0, 15.0]
    assert one_standard_error_choice(folds)['chosen'] == 4       # 4 gains a full nat per fold


def test_tolerant_accuracy_forgives_only_boundaries():
    true = [np.array([0, 0, 1, 1, 2, 2])]
    late = [np.array([0, 0, 0, 1, 2, 2])]            # boundary one step late: forgiven
    wrong = [np.array([0, 2, 1, 1, 2, 2])]           # a wrong phase inside a segment: not
    identity = np.arange(3)
    assert tolerant_accuracy(true, late, identity) == 1.0
    assert tolerant_accuracy(true, wrong, identity) == pytest.approx(5 / 6)


def test_mill_turning_phase_holds_the_turned_samples_held_out(demo):
    _, results = demo
    for f in seeds(results):
        held_out = f['mill']['shares']['held_out']
        assert f['mill']['n_held_out'] == 5
        assert held_out['turned_samples'] > 0
        assert held_out['viterbi_share'] >= 0.7
        assert held_out['predicted_share'] >= 0.7
        sens = f['mill']['margin_sensitivity']
        assert sens['resimulated_labels_match_bags']      # the relabelling rule is the simulator's
        at_3x = [r for r in sens['rows'] if r['margin'] == 3.0][0]
        assert at_3x['strict'] == pytest.approx(f['mill']['segmentation']['held_out']['strict'])
        ablation = f['mill']['ablation']
        assert 'desired_wrist_yaw' not in ablation['features'] and 'synergy' in ablation['features']
        assert 0.0 <= ablation['held_out']['predicted_share'] <= 1.0


def test_live_estimator_matches_offline_filter(demo):
    _, results = demo
    live = results['live']
    assert live['n_steps'] >= 20
    # every step of the episode reached the recorder's bag: none lost to discovery
    assert live['n_online_messages'] == live['n_offline_steps'], live
    assert live['max_abs_diff_to_offline'] < 1e-6
    assert live['online_accuracy'] >= 0.7


def test_readme_results_table_is_written_from_the_summary(demo, tmp_path):
    import importlib.util
    from pathlib import Path
    out, _ = demo
    path = Path(__file__).resolve().parents[2] / 'scripts' / 'readme_results.py'
    spec = importlib.util.spec_from_file_location('readme_results', path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    readme = tmp_path / 'README.md'
    readme.write_text('intro\n<!-- results:begin -->\nold table\n<!-- results:end -->\nmid\n'
                      '<!-- control:begin -->\nold control\n<!-- control:end -->\nrest\n')
    args = ['--summary', str(out / 'summary.json'), '--readme', str(readme)]
    assert script.main(args + ['--check']) == 1                 # out of date
    assert script.main(args) == 0
    text = readme.read_text()
    assert 'old table' not in text and text.startswith('intro\n') and text.endswith('rest\n')
    assert 'old control' not in text and '\nmid\n' in text
    summary = json.loads((out / 'summary.json').read_text())
    star_push = summary['control']['push']['controllers']['STAR-MPC']
    assert (f'| push | STAR-MPC | {star_push["successes"]}/{star_push["episodes"]} = '
            f'{star_push["success_rate"]:.2f} (') in text
    ratio = summary['headline']['push_box_ratio']
    assert f'{ratio["median"]:.2f} [{ratio["min"]:.2f}–{ratio["max"]:.2f}]' in text
    assert script.main(args + ['--check']) == 0
    # another machine's run: a number beyond its row's tolerance fails the check
    summary['headline']['push_box_ratio']['median'] += 0.5
    other = tmp_path / 'other.json'
    other.write_text(json.dumps(summary))
    assert script.main(['--summary', str(other), '--readme', str(readme), '--check']) == 1


def test_control_runs_on_every_seed_with_the_models_the_study_kept(demo):
    out, results = demo
    from star_ros.model import load_model
    for f in seeds(results):
        seed_dir = out / 'seeds' / f'seed_{f["seed"]}'
        for task in ('push', 'mill'):
            records = f['control'][task]['records']
            n = len(records['STAR-MPC'])
            assert n > 0 and all(len(records[c]) == n for c in records)
            # one denominator: every controller ran the full episode
            assert len({r['transitions'] for c in records for r in records[c]}) == 1
            assert (seed_dir / f'control_{task}_episode.png').stat().st_size > 10_000
        # the mill STAR the study saved (and scored) is the kept one
        mill = load_model(seed_dir / 'models' / 'mill_star.npz')
        kept = [r for r in f['mill']['restarts'] + f['mill']['remedy']['restarts'] if r['kept']]
        assert len(kept) == 1
        assert mill.training_summary_['objective'] == pytest.approx(kept[0]['objective'])
    pooled = results['control']['mill']
    assert pooled['seeds'] == sorted(results['seeds'])
    star = pooled['controllers']['STAR-MPC']
    assert star['episodes'] == len(results['seeds']) * pooled['episodes_per_seed']
    assert star['success_ci95'][0] <= star['success_rate'] <= star['success_ci95'][1]


def test_report_directory_is_complete(demo):
    out, results = demo
    for name in ('report.md', 'summary.json', 'push_prediction_errors.png', 'push_breakaway.png',
                 'em_convergence.png', 'em_restarts.png', 'push_phase_count.png',
                 'scene_push_free.png', 'scene_mill_grasp.png',
                 'seeds/seed_0/push_posterior_star.png', 'seeds/seed_0/mill_posterior.png',
                 'seeds/seed_0/live_posterior.png', 'seeds/seed_0/models/push_star.npz',
                 'seeds/seed_1/models/push_arhmm.npz', 'seeds/seed_1/models/mill_star.npz',
                 'seeds/seed_1/models/mill_arhmm.npz', 'seeds/seed_1/control_mill_episode.png',
                 'seeds/seed_1/figures.json'):
        assert (out / name).is_file(), name
    summary = json.loads((out / 'summary.json').read_text())
    star = summary['headline']['push_box_end_rms_star_cm']['median']
    assert f'**{star:.2f}**' in (out / 'report.md').read_text()
    assert any((out / 'seeds' / 'seed_1' / 'bags').rglob('metadata.yaml'))


def test_the_fetch_study_is_in_the_report(demo):
    """The robot written by others (MuJoCo): every seed scored against its physics labels,
    or the section says why it was skipped."""
    out, results = demo
    text = (out / 'report.md').read_text()
    assert '## A robot written by others: Fetch pushing' in text
    fetch = results['fetch']
    if 'skipped' in fetch:
        assert 'Skipped:' in text
        return
    assert [s['seed'] for s in fetch['seeds']] == [0, 1]
    for s in fetch['seeds']:
        assert s['true_phases'] == 2 and s['k_selection']['chosen'] in (1, 2, 3, 4)
        star = s['models'][f"star_K{s['k_selection']['chosen']}"]
        assert 0.5 < star['strict'] <= star['tolerant'] <= 1.0
        assert len(star['forecast_mm']) == 11 and star['forecast_mm'][10] > star['forecast_mm'][1]
    assert (out / 'fetch' / 'fetch.json').exists()
