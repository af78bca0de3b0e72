"""The closed-loop control sections of the demo report and the README, pooled over seeds."""
from __future__ import annotations

UNITS = {'push': 'm', 'mill': 'rad'}


def _p(p: float) -> str:
    return f'{p:.2g}' if p >= 0.001 else f'{p:.1e}'


def pooled_table(control: dict, timing: bool = True) -> list[str]:
    """One row per task and controller: success with Wilson 95 %, median final error with a
    bootstrap 95 % interval, mean steps (a failure = the episode length), violations per
    transition and (``timing``) the median plan time, which depends on the machine's load."""
    lines = ['| task | controller | success (95 % CI) | final error, median (95 % CI) | '
             'steps to goal, mean (failure = episode length) | violations per transition |' +
             (' plan ms/step |' if timing else ''), '|---|---|---|---|---|---|' +
             ('---|' if timing else '')]
    for task, pooled in control.items():
        unit = UNITS.get(task, '')
        for name, r in pooled['controllers'].items():
            lo, hi = r['success_ci95']
            elo, ehi = r['final_error_median_ci95']
            slo, shi = r['steps_mean_ci95']
            ms = '-' if r['plan_ms_median'] is None else f'{r["plan_ms_median"]:.1f}'
            lines.append(
                f'| {task} | {name} | {r["successes"]}/{r["episodes"]} = {r["success_rate"]:.2f} '
                f'({lo:.2f}–{hi:.2f}) | {r["final_error_median"]:.3f} ({elo:.3f}–{ehi:.3f}) {unit} | '
                f'{r["steps_mean"]:.1f} ({slo:.1f}–{shi:.1f}) | {r["violations"]}/{r["transitions"]} '
                f'= {r["violations_per_transition"]:.3f} |' + (f' {ms} |' if timing else ''))
    return lines


def paired_lines(control: dict) -> list[str]:
    """The paired tests of STAR-MPC against each other controller, per task, in words."""
    lines = []
    for task, pooled in control.items():
        n = len(pooled['seeds'])
        for other, t in pooled['paired'].items():
            s, e = t['success'], t['final_error']
            lines.append(
                f'- {task}, STAR-MPC vs {other} (same {pooled["episodes_per_seed"]} episodes on '
                f'each of {n} seeds): succeeded where the other failed in {s["a_only"]} episodes, '
                f'the reverse in {s["b_only"]} (exact McNemar p = {_p(s["p"])}); lower final error '
                f'in {e["a_lower"]}, higher in {e["a_higher"]}, tied {e["ties"]} (exact sign test '
                f'p = {_p(e["p"])}); more successes on {t["seeds_more_successes"]} seeds, fewer '
                f'on {t["seeds_fewer_successes"]}.')
    return lines


def per_seed_lines(control: dict) -> list[str]:
    lines = ['| task | controller | ' + ' | '.join(
        f'seed {s}' for s in next(iter(control.values()))['seeds']) + ' |']
    lines.append('|---|---|' + '---|' * len(next(iter(control.values()))['seeds']))
    for task, pooled in control.items():
        for name, counts in pooled['per_seed_success'].items():
            lines.append(f'| {task} | {name} | ' + ' | '.join(
                f'{c}/{pooled["episodes_per_seed"]}' for c in counts) + ' |')
    return lines


def control_sections(results: dict) -> list[str]:
    from .control_study import ControlStudyConfig
    cfg, control = results['config'], results['control']
    steps = ControlStudyConfig()
    d = f'seeds/seed_{cfg.seed}'
    L = ['## Phase-aware control (closed loop with the simulator)', '',
         'Every seed: held-out goals the exploration data never had, each episode run from the '
         'same simulator seed by STAR-MPC, ARHMM-MPC and the scripted policy. The models are '
         'the ones this report evaluates above for that seed (pushing: the best shared start; '
         'mill: the best over the direct and the remedied starts, the ARHMM through the same '
         'procedure from the same starts). Pooled over the seeds; intervals: Wilson 95 % for '
         'rates, percentile bootstrap over the episodes (2000 draws) for the median error and '
         'the mean steps. A failure counts as the episode length in steps '
         f'({steps.push_steps} push, {steps.mill_steps} mill). Violations: transitions breaking a '
         'per-phase constraint under the simulator\'s true phase, over all executed '
         'transitions; every controller runs the full episode (the scripted policy holds still '
         'after its script), so the denominator is the same for all (the Wilson interval of '
         'this rate treats transitions as independent, which consecutive ones are not).', '']
    L += pooled_table(control) + ['', 'Paired tests (episode by episode):', '']
    L += paired_lines(control) + ['', 'Successes per seed:', ''] + per_seed_lines(control)
    L += ['', f'Seed {cfg.seed}\'s episode with the median STAR-MPC final error (every seed\'s: '
          '`seeds/seed_<s>/control_<task>_episode.png`, its tables `control.md`):', '',
          f'![push episode]({d}/control_push_episode.png)', '',
          f'![mill episode]({d}/control_mill_episode.png)', '']
    return L
