"""The demo's markdown report and its machine-readable summary, over all seeds."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import plots, plots_seeds
from .report_mill import mill_sections

PAPER = {'star_end_rms_cm': 3.85, 'arhmm_end_rms_cm': 11.19, 'mill_firm_fraction': 0.91}


def summary(results: dict) -> dict:
    """The headline figures (median, range, per seed) as plain JSON; the seeds' full figures
    are in ``seeds/seed_<s>/figures.json``."""
    out = {'config': asdict(results['config']), 'seeds': sorted(results['seeds']),
           'headline': results['headline'],
           'seconds': {'seeds': results['seconds_seeds'], 'total': results.get('seconds_total')}}
    if 'live' in results:
        live = results['live']
        out['live'] = {'seed': results['config'].seed,
                       **{k: live[k] for k in ('online_accuracy', 'n_steps',
                                               'max_abs_diff_to_offline')}}
    if 'control' in results:
        out['control'] = results['control']
    return out


def _fmt(value, digits):
    if isinstance(value, float) and float(value).is_integer() and digits == 0:
        return f'{int(value)}'
    return f'{value:.{digits}f}'


def digits_of(name: str) -> int:
    if name.startswith('push_k') or 'split_starts' in name:
        return 0
    return 2 if name.endswith('_cm') or 'ratio' in name else 3


def headline_table(headline: dict, seeds) -> list[str]:
    lines = ['| figure | ' + ' | '.join(f'seed {s}' for s in seeds) + ' | median [min – max] |',
             '|---|' + '---|' * len(seeds) + '---|']
    for name, h in headline.items():
        d = digits_of(name)
        cells = ' | '.join(_fmt(v, d) for v in h['values'])
        lines.append(f'| {h["description"]} | {cells} | **{_fmt(h["median"], d)}** '
                     f'[{_fmt(h["min"], d)} – {_fmt(h["max"], d)}] |')
    return lines


def _per_seed(results, fn) -> list:
    return [fn(results['seeds'][s]) for s in sorted(results['seeds'])]


def write_figures(out: Path, results: dict) -> None:
    seeds = [results['seeds'][s] for s in sorted(results['seeds'])]
    first = results['seeds'][results['config'].seed]
    plots.horizon_figure(seeds, first, out / 'push_prediction_errors.png')
    plots.breakaway_figure(seeds, out / 'push_breakaway.png')
    plots.convergence_figure(seeds, out / 'em_convergence.png')
    plots_seeds.restart_figure(seeds, out / 'em_restarts.png')
    plots_seeds.phase_count_figure(seeds, out / 'push_phase_count.png')
    try:
        from . import scenes
        scenes.render_all(out)
    except Exception as exc:        # rendering is illustration only: report, do not fail
        (out / 'scenes_error.txt').write_text(f'scene rendering failed: {exc!r}\n')


def _phase_lines(described: list[dict]) -> list[str]:
    lines = []
    for ph in described:
        truth = ', '.join(f'{k} {v}' for k, v in ph['true_phases'].items()) or 'no test step'
        trig = '; '.join(f'from {t["from"]}: ' + ', '.join(f'`{f}` {w:+.1f}' for f, w in t['features'])
                         for t in ph['triggered_by'])
        lines.append(f'- phase {ph["phase"]}: B {ph["B"]}; occupancy {100 * ph["occupancy"]:.0f} %; '
                     f'test steps (Viterbi) by true phase: {truth}; entered {trig or "-"}')
    return lines


def push_sections(results: dict) -> list[str]:
    cfg, seeds = results['config'], sorted(results['seeds'])
    first = results['seeds'][cfg.seed]['push']
    L = ['## Pushing (Section IV-A)', '',
         f'STAR and the ARHMM, 3 phases, A = I and only B learned, from the same {cfg.restarts} '
         f'EM starts (each keeps its best by training objective); {cfg.push_train} training and '
         f'{cfg.push_test} test trials per seed, {cfg.samples_per_trial} sampled trajectories per '
         'test trial under the recorded actions (Fig. 4 protocol).', '',
         '![prediction errors](push_prediction_errors.png)', '',
         'Left: RMS error per horizon (what the table reports), every seed thin, the median over '
         f'seeds thick. Right: seed {cfg.seed}, mean ± std (the paper\'s display) next to the '
         '10–90 % quantile band of the errors.', '',
         '### Feature ablation: the paper\'s features vs the shipped ones', '',
         'The paper\'s transition features are the hand relative to its desired position (and a '
         'bias); `config/push.yaml` adds the box relative to the hand (`box_x - hand_x`). Both '
         'models, same trajectories, same starts, every seed:', '',
         '| seed | shipped: box RMS STAR / ARHMM (ratio) | paper features: box RMS STAR / ARHMM (ratio) |'
         ' shipped: STAR seg. test | paper features: STAR seg. test | same Viterbi phase |',
         '|---|---|---|---|---|---|']
    for s in seeds:
        p = results['seeds'][s]['push']
        a = p['ablation']
        L.append(f'| {s} | {p["prediction"]["STAR"]["box"]["end_rms_cm"]:.2f} / '
                 f'{p["prediction"]["ARHMM"]["box"]["end_rms_cm"]:.2f} ({p["ratio"]["box"]:.2f}) | '
                 f'{a["end_rms_cm"]["STAR"]["box"]:.2f} / {a["end_rms_cm"]["ARHMM"]["box"]:.2f} '
                 f'({a["ratio"]["box"]:.2f}) | {p["segmentation"]["STAR"]["test"]:.3f} | '
                 f'{a["segmentation"]["STAR"]["test"]:.3f} | '
                 f'{100 * a.get("viterbi_agreement_with_shipped", float("nan")):.1f} % |')
    L += [''] + what_metrics_show(results) + ['', '### Segmentation against the simulator\'s ground truth', '',
          'Viterbi paths, best one-to-one matching of learned to true phases; "±1" counts a step '
          'as right when the true phase one step before or after matches (a boundary one step '
          'off), the matching unchanged.', '',
          '| seed | STAR train | STAR test | STAR test ±1 | ARHMM test | ARHMM test ±1 |',
          '|---|---|---|---|---|---|']
    for s in seeds:
        g = results['seeds'][s]['push']['segmentation']
        L.append(f'| {s} | {g["STAR"]["train"]:.3f} | {g["STAR"]["test"]:.3f} | '
                 f'{g["STAR"]["test_tolerant"]:.3f} | {g["ARHMM"]["test"]:.3f} | '
                 f'{g["ARHMM"]["test_tolerant"]:.3f} |')
    L += ['', 'Sensitivity to the label threshold: the sliding label needs the box to move more '
          'than a threshold in the step (the simulator uses 5 mm, half the set-point advance). '
          'Test steps relabelled from the re-simulated physics with other thresholds (the models '
          'unchanged), STAR test accuracy strict / ±1, median over seeds:', '',
          '| threshold | ' + ' | '.join(f'{r["threshold_mm"]:.0f} mm' for r in
                                         first['label_sensitivity']['rows']) + ' |',
          '|---|' + '---|' * len(first['label_sensitivity']['rows'])]
    for m in ('STAR', 'ARHMM'):
        cells = []
        for i in range(len(first['label_sensitivity']['rows'])):
            st = np.median(_per_seed(results, lambda f: f['push']['label_sensitivity']['rows'][i][m]['strict']))
            to = np.median(_per_seed(results, lambda f: f['push']['label_sensitivity']['rows'][i][m]['tolerant']))
            cells.append(f'{st:.3f} / {to:.3f}')
        L.append(f'| {m} | ' + ' | '.join(cells) + ' |')
    L += ['', '![STAR posterior](seeds/seed_%d/push_posterior_star.png)' % cfg.seed, '']
    L += phase_count_section(results) + push_interpretation(results)
    return L


def what_metrics_show(results: dict) -> list[str]:
    """What each pushing metric can and cannot tell about STAR against the ARHMM."""
    agree = _per_seed(results, lambda f: f['push']['ablation'].get('viterbi_agreement_with_shipped',
                                                                   float('nan')))
    return [
        '**What the metrics can show.** STAR and the ARHMM differ only in the transitions. '
        '*Viterbi segmentation* hardly depends on them: with the whole episode in view the '
        'emission (the dynamics\' fit to s_t+1) decides the phase, and a transition model only '
        'moves a boundary by a step where two phases explain a step equally well. The last '
        'column says it on this data: STAR with the paper\'s features and STAR with the '
        f'shipped ones assign the same Viterbi phase to {100 * min(agree):.1f}–'
        f'{100 * max(agree):.1f} % of the test steps, although their prediction ratios differ '
        'by a factor of about three. So equal segmentation does not validate the '
        'transitions, and it cannot separate STAR from the ARHMM. *Open-loop prediction* (Fig. 4) '
        'is where the transitions matter: sampled forward under the recorded actions with no '
        'future states, the model must predict *when* the phase switches; this is the figure '
        'in which STAR and the ARHMM differ. The *one-step-ahead phase* (mill, "predicted") is '
        'the filter\'s prior before the step is seen, so it depends on the transitions too. '
        '*Closed-loop control* tests whether the planner can use them.']


def phase_count_section(results: dict) -> list[str]:
    cfg, seeds = results['config'], sorted(results['seeds'])
    L = ['### Number of phases', '',
         'Declared rule: cross-validation over the training trials, folds shared by every K; the '
         'chosen K is the smallest whose held-out log-likelihood per transition falls short of '
         'the best K\'s by at most one standard error of that shortfall over the folds. BIC and '
         'the plain argmax of the CV mean next to it.', '',
         '| seed | K by 1-SE rule | K of max CV mean | K by BIC | test seg. K = ' +
         ' / '.join(str(k) for k in cfg.phase_counts) + ' |', '|---|---|---|---|---|']
    for s in seeds:
        pc = results['seeds'][s]['push']['phase_count']
        acc = ' / '.join(f'{r["accuracy"]:.2f}' for r in pc['rows'])
        L.append(f'| {s} | {pc["chosen"]} | {pc["chosen_by_max_cv"]} | {pc["chosen_by_bic"]} | {acc} |')
    L += ['', k_distribution(results), '']
    pc = results['seeds'][cfg.seed]['push']['phase_count']
    L += ['', f'Seed {cfg.seed} in detail:', '',
          '| K | CV log-lik per transition | shortfall to best ± SE | BIC | test seg. | ±1 |',
          '|---|---|---|---|---|---|']
    for r in pc['rows']:
        L.append(f'| {r["n_phases"]} | {r["cv_loglik"]:.2f} | {r["cv_shortfall"]:.2f} ± '
                 f'{r["cv_shortfall_se"]:.2f} | {r["bic"]:.0f} | {r["accuracy"]:.3f} | '
                 f'{r["accuracy_tolerant"]:.3f} |')
    L += ['', '![phase count](push_phase_count.png)', '']
    for k, described in pc['described'].items():
        L += [f'Phases of the K = {k} model (seed {cfg.seed}; the other seeds\' in '
              '`seeds/seed_<s>/figures.json`, `push.phase_count.described`; "entered": the strongest '
              'features of each transition into the phase, weight relative to staying, standardized '
              'features, from phases holding ≥ 2 % of the data):', '']
        L += _phase_lines(described) + ['']
    return L


def k_distribution(results: dict) -> str:
    """How often each rule chose each K over the seeds, in words."""
    parts = []
    for key, label in (('chosen', 'one-SE rule'), ('chosen_by_bic', 'BIC'),
                       ('chosen_by_max_cv', 'largest CV mean')):
        ks = _per_seed(results, lambda f: f['push']['phase_count'][key])
        counts = {k: ks.count(k) for k in sorted(set(ks))}
        parts.append(f'{label}: ' + ', '.join(f'K = {k} on {c}' for k, c in counts.items()))
    return (f'K chosen over the {len(results["seeds"])} seeds — ' + '; '.join(parts) +
            '. "many-to-one" (figure) reads every learned phase as the true phase it overlaps '
            'most, so a K = 4 model that splits a true phase is not penalized as one-to-one '
            'matching penalizes it by construction.')


def push_interpretation(results: dict) -> list[str]:
    cfg = results['config']
    p = results['seeds'][cfg.seed]['push']
    L = [f'### What the 3-phase STAR model says (seed {cfg.seed})', '', 'B in words:', '']
    L += [f'- {line}' for line in p['dynamics_words']]
    L += ['', 'Largest transition weights (standardized features, relative to staying):', '']
    for row in p['transition_weights']:
        L.append(f'- {row["from"]} → {row["to"]}: ' +
                 ', '.join(f'`{f}` {w:+.2f}' for f, w in row['features']))
    L += ['', '![breakaway](push_breakaway.png)', '',
          'p(stiction → sliding | s) against the hand lag behind its set-point (the spring force '
          'is Kp times it): the curve with the other state dimensions at their median over the '
          'stiction steps, one per seed; dots: the test steps that left a Viterbi stiction step. '
          'Coulomb\'s law puts the breakaway at a lag of mu_s m g / Kp = 4.4–7.8 cm for the '
          'simulated boxes (3–4 kg, mu_s 0.45–0.6, Kp 300 N/m).', '', flat_breakaway(results), '']
    return L


def flat_breakaway(results: dict) -> str:
    """The seeds whose breakaway curve does not rise with the hand lag, and where their
    Viterbi paths leave stiction instead."""
    from .evaluation import FLAT_BREAKAWAY_RISE, is_flat_breakaway
    flat = [s for s in sorted(results['seeds'])
            if is_flat_breakaway(results['seeds'][s]['push']['breakaway'])]
    if not flat:
        return (f'Every seed\'s curve rises by at least {FLAT_BREAKAWAY_RISE} over 0–10 cm of lag.')
    words = []
    for s in flat:
        b = results['seeds'][s]['push']['breakaway']
        p = b['probability'] or [float('nan')]
        exits = ', '.join(f'{n} {c}×' for n, c in b.get('exits_from_stiction', {}).items())
        words.append(f'seed {s} (p between {min(p):.2f} and {max(p):.2f}; its Viterbi paths on '
                     f'the test trials leave stiction to: {exits or "nowhere"})')
    return ('Flat curves (dashed; rising by less than '
            f'{FLAT_BREAKAWAY_RISE} over 0–10 cm of lag): ' + '; '.join(words) + '. On these seeds '
            'the kept model does not tie the breakaway to the spring force: it routes the '
            'stiction → sliding switch through another phase (e.g. stiction → free → sliding) '
            'or triggers it by other features, so its curve through this slice is flat.')


def write_report(out: Path, results: dict) -> Path:
    cfg, seeds = results['config'], sorted(results['seeds'])
    L = ['# star_ros: the paper\'s experiments on the built-in simulator', '',
         'Reproduction of Kroemer, van Hoof, Neumann and Peters, *Learning to Predict Phases of '
         'Manipulation Tasks as Hidden States*, Section IV, on the pybullet simulation '
         '(`star_ros.sim`; its physics against the real hardware: `star_ros/sim/README.md`). '
         'Every number was computed by this run; the paper\'s are quoted for comparison only.', '',
         f'Seeds {", ".join(map(str, seeds))}; per seed {cfg.push_train} + {cfg.push_test} pushing '
         f'trials, {cfg.mill_episodes} + {cfg.mill_test} mill episodes, {cfg.samples_per_trial} '
         f'samples per test trial, {cfg.restarts} EM starts, at most {cfg.max_iter} iterations. '
         f'Seeds ran in {cfg.workers} processes: {results["seconds_seeds"]:.0f} s.', '',
         '## Headline figures', '', f'Paper: box RMS {PAPER["star_end_rms_cm"]} cm (STAR) vs '
         f'{PAPER["arhmm_end_rms_cm"]} cm (ARHMM), ratio '
         f'{PAPER["star_end_rms_cm"] / PAPER["arhmm_end_rms_cm"]:.2f}; mill firm share '
         f'{100 * PAPER["mill_firm_fraction"]:.0f} %.', '']
    L += headline_table(results['headline'], seeds) + ['']
    L += push_sections(results) + mill_sections(results)
    L += ['## EM convergence and restarts', '', '![convergence](em_convergence.png)', '',
          '![restarts](em_restarts.png)', '',
          'Top: log-likelihood per EM iteration of the kept fit, every seed (for a mill model '
          'from the remedy: the EM after the merge). Bottom: how far every start\'s final '
          'training objective lies below the best of its seed (log axis, nats; the best start '
          'and starts tied with it within 1e-3 nats sit on the dotted floor line). Pushing: STAR '
          'and ARHMM starts. Mill: the direct K = 3 starts (circles; crosses: split grasp) and '
          'the remedied ones (squares; plus: split grasp), the kept model ringed.', '']
    if (out / 'scene_push_free.png').exists():
        L += ['## Scenes (pybullet TinyRenderer, headless)', '',
              '![push start](scene_push_free.png) ![push contact](scene_push_contact.png)', '',
              '![mill](scene_mill_grasp.png)', '']
    if 'live' in results:
        live = results['live']
        L += ['## Live estimator over ROS 2', '',
              f'The pushing model of seed {cfg.seed} ran in the `estimator` node while the `sim` '
              f'node played a held-out episode over Fast DDS on loopback. {live["n_steps"]} steps; '
              f'online (filtered) accuracy **{live["online_accuracy"]:.3f}**; the node\'s '
              f'posteriors differ from the offline filter by at most '
              f'{live["max_abs_diff_to_offline"]:.2e}.', '',
              f'![live](seeds/seed_{cfg.seed}/live_posterior.png)', '']
    if 'control' in results:
        from .report_control import control_sections
        L += control_sections(results)
    if 'fetch' in results:
        from .report_fetch import fetch_section
        L += fetch_section(results['fetch'])
    L += ['## Files', '', '- `summary.json`: the headline figures (median, range, per seed); '
          '`seeds/seed_<s>/figures.json`: every figure of seed s',
          '- `seeds/seed_<s>/models/`, `bags/`: the learned models and simulated bags of seed s', '']
    path = out / 'report.md'
    path.write_text('\n'.join(L))
    return path
