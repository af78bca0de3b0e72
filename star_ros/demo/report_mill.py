"""The pepper-mill sections of the demo report (all seeds)."""
from __future__ import annotations

import numpy as np

PAPER_FIRM_FRACTION = 0.91


def _median(results: dict, fn) -> float:
    return float(np.median([fn(results['seeds'][s]) for s in sorted(results['seeds'])]))


def mill_sections(results: dict) -> list[str]:
    cfg, seeds = results['config'], sorted(results['seeds'])
    L = ['## Pepper mill (Section IV-B)', '',
         f'3-phase STAR on {cfg.mill_episodes} training episodes per seed, the best training '
         f'objective of {2 * cfg.restarts} fits ({cfg.restarts} direct K = 3 EM starts and '
         f'{cfg.restarts} remedied ones, below), scored on {cfg.mill_test} held-out episodes of '
         'other simulator seeds. The '
         'turning phase is the one whose B couples the wrist rotation to the mill angle most '
         '(from the parameters, not the labels). "Viterbi" decodes with the whole episode, so it '
         'sees the cap turn; "predicted" is argmax p(ρ_t | s_0..s_t), the phase the filter '
         f'expects before the step (paper: {100 * PAPER_FIRM_FRACTION:.0f} %).', '',
         '| seed | turned samples | firm share Viterbi | predicted | missed (wrist idle, first twist) |'
         ' train Viterbi | seg. strict | ±1 | split-grasp starts | remedy: split starts | kept |'
         ' direct best only: predicted |',
         '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for s in seeds:
        m = results['seeds'][s]['mill']
        h, t, g = m['shares']['held_out'], m['shares']['train'], m['segmentation']['held_out']
        L.append(f'| {s} | {h["turned_samples"]} | {h["viterbi_share"]:.3f} | '
                 f'{h["predicted_share"]:.3f} | {h["predicted_missed"]} '
                 f'({h["predicted_missed_wrist_idle"]}, {h["predicted_missed_first_twist"]}) | '
                 f'{t["viterbi_share"]:.3f} | {g["strict"]:.3f} | {g["tolerant"]:.3f} | '
                 f'{m["split_starts"]}/{len(m["restarts"])} | '
                 f'{m["split_starts_remedy"]}/{len(m["remedy"]["restarts"])} | {m["selected"]} | '
                 f'{m["direct_best"]["predicted_share"]:.3f} |')
    L += ['', '"missed": turned samples the predicted phase puts elsewhere; of them, those with a '
          'zero wrist command (the cap still turning after the twist: the orientation impedance '
          'lags) and those at the first step of a twist (the grasp is judged firm only once the '
          'cap has followed the wrist). A start ends in a *split grasp* when two phases couple '
          'the wrist to the mill (second coupling ≥ 30 % of the largest). Remedy: EM with K = 4 '
          'from the same starts, then the two most similar phases merged '
          '(`StarModel.merge_phases`) and EM continued. The split grasp often has the better '
          'training objective among the direct K = 3 starts, so keeping the best of them does not '
          'avoid it; the model kept ("kept") is the best training objective over the direct and '
          'the remedied starts (no labels; objectives within EM\'s stopping gain, tol × N '
          f'≈ {_median(results, lambda f: f["mill"].get("tie_tolerance", float("nan"))):.3f} '
          'nats, are ties that go to the first start, direct before remedied). "direct best '
          'only": the held-out predicted share had only the direct starts been used.', '',
          split_statistics(results), '']
    return L + segmentation_errors(results) + predicted_misses(results) + \
        feature_ablation(results) + margin_sensitivity(results) + model_in_words(results)


def split_statistics(results: dict) -> str:
    """The split-grasp counts over every seed, and which kind of start the kept model is."""
    seeds = sorted(results['seeds'])
    direct = [results['seeds'][s]['mill']['split_starts'] for s in seeds]
    remedy = [results['seeds'][s]['mill']['split_starts_remedy'] for s in seeds]
    n = len(results['seeds'][seeds[0]]['mill']['restarts'])
    kept = [results['seeds'][s]['mill']['selected'] for s in seeds]
    split_kept = [s for s in seeds if results['seeds'][s]['mill']['shares']['held_out']['split_grasp']]
    arhmm = [s for s in seeds if results['seeds'][s]['mill'].get('arhmm', {}).get('split_grasp')]
    return (f'Split grasps over the {len(seeds)} seeds: {sum(direct)} of {n * len(seeds)} direct '
            f'starts ({min(direct)}–{max(direct)} of {n} per seed, median {np.median(direct):g}), '
            f'{sum(remedy)} of {n * len(seeds)} remedied ones ({min(remedy)}–{max(remedy)} per '
            f'seed, median {np.median(remedy):g}); the kept model is a remedied start on '
            f'{kept.count("remedy")} seeds and a direct one on {kept.count("direct")}; it splits '
            f'the grasp on {len(split_kept)} seeds{_listed(split_kept)}. The ARHMM kept by the '
            f'same procedure (for the control study) splits it on {len(arhmm)}{_listed(arhmm)}.')


def _listed(seeds: list) -> str:
    return f' ({", ".join(map(str, seeds))})' if seeds else ''


def segmentation_errors(results: dict) -> list[str]:
    L = ['Where the held-out segmentation errs (steps by commanded action; true → model phase). '
         'Contact and firm grasp have nearly the same dynamics except when the wrist turns, so on '
         'closing and opening steps only the transitions separate them:', '']
    for s in sorted(results['seeds']):
        g = results['seeds'][s]['mill']['segmentation']['held_out']
        L.append(f'- seed {s}: {g["n_steps"]} steps; ' +
                 ', '.join(f'{k} {v}' for k, v in sorted(g['errors_by_action'].items())) + '; ' +
                 ', '.join(f'{k} {v}' for k, v in sorted(g['errors_by_true_and_model_phase'].items())))
    return L + ['']


def predicted_misses(results: dict) -> list[str]:
    L = ['The desired wrist yaw (rad) at the predicted misses, against its range over the '
         'turned samples predicted right (the paper\'s mill features include this absolute angle, '
         'so the transitions can learn a dependence on it that does not carry over to held-out '
         'episodes twisting further):', '']
    for s in sorted(results['seeds']):
        h = results['seeds'][s]['mill']['shares']['held_out']
        miss = ', '.join(f'{v:+.2f}' for v in sorted(h['missed_desired_wrist_yaw'])) or 'none'
        lo, hi = h['hit_desired_wrist_yaw_range'] or [float('nan')] * 2
        L.append(f'- seed {s}: misses at {miss}; right at {lo:+.2f} … {hi:+.2f}')
    return L + ['']


def feature_ablation(results: dict) -> list[str]:
    L = ['Feature ablation: the same procedure without the desired wrist yaw among the '
         'transition features (`config/mill_no_wrist_yaw_feature.yaml`; the same trajectories):', '',
         '| seed | predicted share: paper features | without wrist yaw | Viterbi without | '
         'seg. strict: paper features | without | split-grasp starts without |',
         '|---|---|---|---|---|---|---|']
    for s in sorted(results['seeds']):
        m = results['seeds'][s]['mill']
        a = m['ablation']
        L.append(f'| {s} | {m["shares"]["held_out"]["predicted_share"]:.3f} | '
                 f'{a["held_out"]["predicted_share"]:.3f} | {a["held_out"]["viterbi_share"]:.3f} | '
                 f'{m["segmentation"]["held_out"]["strict"]:.3f} | {a["segmentation"]["strict"]:.3f} | '
                 f'{a["split_starts"]}/{len(m["restarts"])} |')
    return L + ['']


def margin_sensitivity(results: dict) -> list[str]:
    first = results['seeds'][sorted(results['seeds'])[0]]
    rows = first['mill']['margin_sensitivity']['rows']
    cells = []
    for i in range(len(rows)):
        strict = _median(results, lambda f: f['mill']['margin_sensitivity']['rows'][i]['strict'])
        tolerant = _median(results, lambda f: f['mill']['margin_sensitivity']['rows'][i]['tolerant'])
        cells.append(f'{strict:.3f} / {tolerant:.3f}')
    return ['Sensitivity of the held-out segmentation to the firm-grasp label margin (the '
            'simulator labels a step firm when the grip\'s friction capacity is at least 3x the '
            'cap friction, or the cap followed a twisting wrist); the held-out steps relabelled '
            'from the re-simulated physics, the models unchanged; strict / ±1, median over seeds:',
            '', '| margin | ' + ' | '.join(f'{r["margin"]:g}x' for r in rows) + ' |',
            '|---|' + '---|' * len(rows), '| STAR | ' + ' | '.join(cells) + ' |', '']


def model_in_words(results: dict) -> list[str]:
    cfg = results['config']
    m = results['seeds'][cfg.seed]['mill']
    L = [f'### What the mill model says (seed {cfg.seed})', '']
    L += [f'- {line}' for line in m['dynamics_words']]
    L += ['', 'Largest transition weights:', '']
    for row in m['transition_weights']:
        L.append(f'- {row["from"]} → {row["to"]}: ' +
                 ', '.join(f'`{f}` {w:+.2f}' for f, w in row['features']))
    return L + ['', f'![mill posterior](seeds/seed_{cfg.seed}/mill_posterior.png)', '']
