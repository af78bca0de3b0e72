"""The rules that choose K (star_ros.evaluation.k_rules) on constructed score tables, the
cross-validated table they read (k_scores), and the trainer choosing by --phases-rule."""
import subprocess

import numpy as np
import pytest
import yaml

from ros_helpers import PY, TINY_SPEC, TINY_TYPES, Factory, tiny_stream, write_bag
from star_ros.evaluation.k_rules import (GAIN_FRACTION, RULES, choose, choose_all,
                                        one_standard_error)
from star_ros.model.selection import one_standard_error_choice


def test_one_se_arithmetic_on_a_constructed_table():
    folds = {1: [1.0, 1.2, 0.8, 1.0], 2: [2.0, 2.1, 1.9, 2.0], 3: [2.1, 2.0, 2.2, 2.1]}
    res = one_standard_error(folds)
    d = np.array(folds[3]) - np.array(folds[2])          # K = 3 has the best mean (2.1)
    assert res['best'] == 3
    assert res['shortfall'][2] == pytest.approx(d.mean())
    assert res['standard_errors'][2] == pytest.approx(d.std(ddof=1) / 2)
    # K = 2 falls short by 0.1 with an SE of 0.0707: more than one SE, so K = 3
    assert res['chosen'] == 3 and res['shortfall'][3] == 0.0
    # the trainer's earlier rule (star_ros.model.selection) gives the same numbers
    old = one_standard_error_choice(folds)
    assert old['chosen'] == res['chosen']
    assert old['shortfall'] == pytest.approx(res['shortfall'])
    assert old['standard_errors'] == pytest.approx(res['standard_errors'])
    # a noisier gain of the same mean is within one SE: the smaller K
    noisy = {**folds, 3: [2.4, 1.8, 2.3, 1.9]}
    assert one_standard_error(noisy)['chosen'] == 2


def test_errors_lower_is_better_and_nan_units_are_left_out():
    err = {1: [5.0, 6.0, 5.5], 2: [1.0, 1.1, 0.9], 3: [0.99, 1.12, 0.86]}
    res = one_standard_error(err, larger_is_better=False)
    assert res['best'] == 3 and res['chosen'] == 2
    assert res['means'][1] == pytest.approx(5.5)           # reported in the score's own sign
    assert res['shortfall'][1] == pytest.approx(5.5 - np.mean(err[3]))
    # a unit without a score for one K is dropped for every K (paired differences)
    gap = {k: v + [np.nan if k == 2 else 0.0] for k, v in err.items()}
    assert one_standard_error(gap, larger_is_better=False) == res
    with pytest.raises(ValueError, match='no unit'):
        one_standard_error({1: [np.nan], 2: [1.0]})


def _table(**over):
    t = {'fold_loglik': {1: [0.0, 0.1, -0.1], 2: [1.0, 1.1, 0.9], 3: [1.5, 1.6, 1.4]},
         'episode_loglik': {1: [0.0] * 4, 2: [1.0, 1.2, 0.8, 1.0], 3: [1.0, 1.3, 0.7, 1.0]},
         'fold_forecast': {1: [4.0, 4.2, 3.8], 2: [1.0, 1.1, 0.9], 3: [1.0, 1.1, 0.9]},
         'episode_forecast': {1: [4.0] * 4, 2: [1.0, 1.1, 0.9, 1.0], 3: [1.0, 1.0, 1.0, 1.0]},
         'implausible': {1: [], 2: [], 3: []}, 'bic': {1: 3.0, 2: 2.0, 3: 1.0}}
    t.update(over)
    return t


def test_each_rule_reads_its_own_scores():
    t = _table()
    assert choose_all(t) == {'loglik': 3, 'loglik-episodes': 2, 'forecast': 2,
                             'forecast-folds': 2, 'loglik-plausible': 3,
                             'loglik-and-forecast': 2, 'loglik-gain': 3}
    # the combined rule is the smaller K: here the forecast's; where the forecast wants
    # more phases than the likelihood supports, the likelihood's
    both = choose(t, 'loglik-and-forecast')
    assert both['loglik']['chosen'] == 3 and both['forecast']['chosen'] == 2
    more = _table(episode_forecast={1: [4.0] * 4, 2: [2.0, 2.1, 1.9, 2.0], 3: [1.0] * 4},
                  fold_loglik={1: [0.0, 0.1, -0.1], 2: [1.0, 1.1, 0.9], 3: [1.0, 1.3, 0.85]})
    assert [choose(more, r)['chosen'] for r in ('loglik', 'forecast', 'loglik-and-forecast')] \
        == [2, 3, 2]
    assert choose(t, 'forecast')['candidates'] == [1, 2, 3]
    # K = 3 flagged implausible: the vetoing rule chooses among 1 and 2 only
    flagged = _table(implausible={1: [], 2: [], 3: [{'phase': 2, 'reasons': ['x']}]})
    res = choose(flagged, 'loglik-plausible')
    assert res['candidates'] == [1, 2] and res['chosen'] == 2
    # every K flagged: no veto (the rule falls back to all candidates)
    every = _table(implausible={k: [{'phase': 0, 'reasons': ['x']}] for k in (1, 2, 3)})
    assert choose(every, 'loglik-plausible')['chosen'] == 3
    with pytest.raises(ValueError, match='unknown K rule'):
        choose(t, 'aic')
    assert set(RULES) == set(choose_all(t))


def test_the_gain_floor_ignores_a_consistent_but_small_gain():
    """K = 3 gains 0.05 nats on every fold: over one SE (0.0058), so the plain rule takes it;
    but 0.05 is 3 % of what K = 2 gains over K = 1 (1.6), under the 10 % floor."""
    folds = {1: [0.0, 0.2, -0.2, 0.1], 2: [1.6, 1.8, 1.4, 1.7], 3: [1.64, 1.86, 1.45, 1.76]}
    plain, floored = one_standard_error(folds), one_standard_error(folds, gain_fraction=GAIN_FRACTION)
    assert plain['chosen'] == 3 and floored['chosen'] == 2
    gain = np.mean(folds[3]) - np.mean(folds[1])
    assert floored['tolerance'][2] == pytest.approx(GAIN_FRACTION * gain)
    assert plain['tolerance'][2] == pytest.approx(plain['standard_errors'][2])
    # the floor is a fraction of the robot's own gain: the same in any unit or offset
    scaled = {k: [10 * v + 7 for v in f] for k, f in folds.items()}
    assert one_standard_error(scaled, gain_fraction=GAIN_FRACTION)['chosen'] == 2
    # a gain of 20 % of it is kept
    big = {**folds, 3: [v + 0.32 for v in folds[2]]}
    assert one_standard_error(big, gain_fraction=GAIN_FRACTION)['chosen'] == 3
    # the rule by name reads the fold log-likelihoods with the floor
    t = _table(fold_loglik=folds)
    assert choose(t, 'loglik')['chosen'] == 3 and choose(t, 'loglik-gain')['chosen'] == 2


def test_a_reference_k_counts_for_the_gain_but_is_not_chosen():
    """The trainer scores K = 1 when the user's range starts at 2: the floor is measured
    from it, and the choice stays in the range."""
    folds = {1: [0.0, 0.2, -0.2, 0.1], 2: [1.6, 1.8, 1.4, 1.7], 3: [1.64, 1.86, 1.45, 1.76]}
    t = _table(fold_loglik=folds, choose_from=[2, 3])
    res = choose(t, 'loglik-gain')
    assert res['chosen'] == 2 and res['candidates'] == [2, 3]
    # K = 1 would be chosen if allowed (within one SE of the best on a flat curve) ...
    flat = {1: [1.0, 1.1, 0.9, 1.0], 2: [1.02, 1.08, 0.93, 1.0], 3: [1.0, 1.09, 0.92, 0.99]}
    assert one_standard_error(flat, gain_fraction=GAIN_FRACTION)['chosen'] == 1
    # ... but outside the allowed K, the smallest allowed K within the tolerance
    assert one_standard_error(flat, gain_fraction=GAIN_FRACTION, allowed=[2, 3])['chosen'] == 2
    # no allowed K within its tolerance: the allowed K nearest the best
    steep = {1: [0.0, 0.1, -0.1], 2: [1.0, 1.1, 0.9], 3: [3.0, 3.1, 2.9]}
    assert one_standard_error(steep, allowed=[1, 2])['chosen'] == 2


# ------------------------------------------------------------------- scores from real fits
def noisy_episode(rng, T=40):
    """Two dynamic regimes (x gains 0.5 below x = 1, 1.5 above) and, inside the first, a
    stretch (0.5 <= x < 1) where y's noise is ten times larger with the same mean: a third
    phase buys likelihood there but not a better forecast."""
    s, a = np.zeros((T + 1, 2)), rng.uniform(0.05, 0.15, size=(T, 1))
    lab = np.zeros(T, dtype=int)
    s[0] = [rng.uniform(0.0, 0.3), rng.normal()]
    for t in range(T):
        x = s[t, 0]
        lab[t] = 0 if x < 1.0 else 1
        s[t + 1, 0] = x + (0.5 if x < 1.0 else 1.5) * a[t, 0] + rng.normal(0, 0.003)
        s[t + 1, 1] = s[t, 1] + rng.normal(0, 0.03 if 0.5 <= x < 1.0 else 0.003)
    return s, a, lab


@pytest.fixture(scope='module')
def noisy(tmp_path_factory):
    rng = np.random.default_rng(3)
    eps = [noisy_episode(rng) for _ in range(8)]
    d = tmp_path_factory.mktemp('krules')
    bag = write_bag(d / 'bag', tiny_stream(eps, Factory('rosbags')), TINY_TYPES)
    spec = d / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    return {'eps': eps, 'bag': bag, 'spec': spec, 'dir': d}


def test_scores_keep_the_loglik_folds_and_use_the_library_forecast(noisy):
    from star_ros.evaluation.k_scores import (cross_validate_scores, forecast_error_sums,
                                              forecast_scale)
    from star_ros.model import StarModel
    from star_ros.model.selection import cross_validate_n_phases
    trajs = [(s, a) for s, a, _ in noisy['eps']]
    kw = dict(max_iter=15, random_state=1)
    table = cross_validate_scores(trajs, [1, 2], n_folds=3, horizon=5, model_kw=dict(kw))
    cv = cross_validate_n_phases(trajs, [1, 2], n_folds=3, **dict(kw))
    for k in (1, 2):
        assert table['fold_loglik'][k] == pytest.approx(cv.fold_loglik[k], rel=1e-10)
        assert table['bic'][k] == pytest.approx(cv.bic[k], rel=1e-10)
    # the forecast error of one episode, by hand through StarModel.forecast from each start
    m = StarModel(n_phases=2, **kw).fit(trajs[1:])
    s, a = trajs[0]
    scale = forecast_scale(trajs, [0, 1])
    assert scale == pytest.approx(np.concatenate([s for s, _ in trajs]).var(0))
    total, count = forecast_error_sums(m, s, a, 5, [0, 1], scale)
    by_hand = [((m.forecast(s[:t + 1], a[:t], a[t:t + 5]).mean - s[t + 1:t + 6]) ** 2 / scale).sum()
               for t in range(len(a) - 4)]
    assert count == 2 * 5 * (len(a) - 4) and total == pytest.approx(sum(by_hand), rel=1e-9)
    # K = 1 cannot follow the change of gain: its held-out forecast error is the larger
    assert np.nanmean(table['episode_forecast'][1]) > 1.5 * np.nanmean(table['episode_forecast'][2])


def _trainer(noisy, rule, out, lo='1'):
    return subprocess.run([PY, '-m', 'star_ros.nodes.trainer', str(noisy['bag']), '--task',
                           str(noisy['spec']), '--phases', 'auto', '--phases-range', lo, '3',
                           '--cv-folds', '4', '--max-iter', '30', '--phases-horizon', '5',
                           '--phases-rule', rule, '--out', str(out), '--quiet'],
                          capture_output=True, text=True, timeout=300)


def test_trainer_chooses_by_the_rule_it_is_given(noisy):
    """A noise-only regime: the log-likelihood rule spends a phase on it, the forecast rule
    does not; the trainer prints the table with both and keeps the rule's K."""
    from star_ros.model import load_model
    chosen = {}
    for rule in ('loglik', 'forecast', 'loglik-and-forecast', 'loglik-gain'):
        out = noisy['dir'] / f'{rule}.npz'
        proc = _trainer(noisy, rule, out)
        assert proc.returncode == 0, proc.stderr
        assert f"number of phases: rule '{rule}'" in proc.stdout
        table = [ln.split() for ln in proc.stdout.splitlines() if ln.strip()[:1].isdigit()]
        assert [r[0] for r in table[:3]] == ['1', '2', '3']
        meta = load_model(out).metadata_['phase_count_choice']
        assert meta['rule'] == rule and load_model(out).n_phases == meta['chosen']
        assert f'chosen K = {meta["chosen"]} by {rule!r}' in proc.stdout
        chosen[rule] = meta['chosen']
        assert meta['by_rule'][rule] == meta['chosen']
    # the noise-only phase gains 0.15 nats of the 3.9 that phases gain over K = 1: under the
    # gain floor, so the default drops it as the forecast does
    assert chosen == {'loglik': 3, 'forecast': 2, 'loglik-and-forecast': 2, 'loglik-gain': 2}


def test_the_trainer_scores_k1_as_the_reference_of_a_range_above_it(noisy):
    from star_ros.model import load_model
    out = noisy['dir'] / 'range23.npz'
    proc = _trainer(noisy, 'loglik-gain', out, lo='2')
    assert proc.returncode == 0, proc.stderr
    rows = [ln for ln in proc.stdout.splitlines() if ln.strip()[:1].isdigit()]
    assert rows[0].split()[0] == '1' and 'reference of the gain, not a candidate' in rows[0]
    meta = load_model(out).metadata_['phase_count_choice']
    assert meta['chosen'] == 2 and load_model(out).n_phases == 2
    assert [r['n_phases'] for r in meta['rows'] if not r['reference_only']] == [2, 3]


def test_rules_study_tables_count_the_hits_per_rule():
    """k_rules_study's summary (the table in docs/your_robot.md) from saved score tables:
    the rules applied again to JSON-keyed tables, hits counted against the true K."""
    import json
    from star_ros.demo.k_rules_study import retable, summary_table
    saved = json.loads(json.dumps([dict(task='push', seed=0, true_phases=2, table=_table()),
                                   dict(task='mill', seed=1, true_phases=3, table=_table())]))
    rows = retable(saved)
    assert rows[0]['by_rule'] == choose_all(_table()) and rows[0]['bic_choice'] == 3
    text = '\n'.join(summary_table(rows))
    assert '| push | 0 | 2 | 3 | **2** | **2** | **2** | 3 | **2** | 3 | 3 |' in text
    assert '| hits | | | 1/2 | 1/2 | 1/2 | 1/2 | 1/2 | 1/2 | 1/2 | 1/2 |' in text


def test_rules_study_sweeps_the_gain_floor():
    """--sweep: the loglik-gain rule's hits at other floors (0 = the plain loglik rule)."""
    from star_ros.demo.k_rules_study import gain_sweep
    folds = {1: [0.0, 0.2, -0.2, 0.1], 2: [1.6, 1.8, 1.4, 1.7], 3: [1.64, 1.86, 1.45, 1.76]}
    rows = [dict(task='fetch', seed=0, true_phases=2, table=_table(fold_loglik=folds)),
            dict(task='push', seed=0, true_phases=3, table=_table(fold_loglik=folds))]
    text = '\n'.join(gain_sweep(rows, [0.0, 0.1]))
    assert '| 0% | 1/2 | 0/1 | 1/1 |' in text        # the plain rule takes 3
    assert '| 10% | 1/2 | 1/1 | 0/1 |' in text       # the floor takes 2
