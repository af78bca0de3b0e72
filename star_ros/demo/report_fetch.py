"""The Fetch study's report section (``fetch_study.run_fetch_study`` results -> markdown)."""
from __future__ import annotations

__all__ = ['fetch_section', 'fetch_table', 'rule_table']


def _row(seed: dict, key: str, horizons=(1, 5, 10)) -> str:
    m = seed['models'].get(key)
    if m is None:
        return ''
    fc = ' / '.join(f'{m["forecast_mm"][h]:.2f}' for h in horizons)
    mean = m.get('mean_forecast_rms_mm')
    return (f'{m["strict"]:.3f} / {m["tolerant"]:.3f} | {fc} | '
            + (f'{mean[horizons[-1]]:.2f}' if mean else '-'))


def fetch_table(res: dict) -> list[str]:
    """One row per seed and model: K choice, segmentation, forecast error by horizon."""
    L = ['| seed | K: chosen (BIC) / true | model | segmentation strict / ±1 | block error 1 / 5 / 10 '
         'steps, sampled (mm) | RMS of the mean forecast, 10 steps (mm) | implausible phases |',
         '|---|---|---|---|---|---|---|']
    for seed in res['seeds']:
        ks = seed['k_selection']
        for key in sorted(seed['models']):
            flags = '; '.join(f'{f["phase"]}: {", ".join(f["reasons"])}'
                              for f in seed['models'][key]['implausible']) or 'none'
            L.append(f'| {seed["seed"]} | {ks["chosen"]} ({ks["bic_choice"]}) / '
                     f'{seed["true_phases"]} | {key} | {_row(seed, key)} | {flags} |')
    return L


def rule_table(res: dict) -> list[str]:
    """One row per seed: the K of every rule of ``--phases auto`` (the chosen rule first)."""
    seeds = [s for s in res['seeds'] if s['k_selection'].get('by_rule')]
    if not seeds:
        return []
    rules = list(seeds[0]['k_selection']['by_rule'])
    L = ['| seed | true K | ' + ' | '.join(rules) + ' | BIC |', '|---|---|' + '---|' * (len(rules) + 1)]
    for seed in seeds:
        ks = seed['k_selection']
        L.append(f'| {seed["seed"]} | {seed["true_phases"]} | '
                 + ' | '.join(str(ks['by_rule'][r]) for r in rules) + f' | {ks["bic_choice"]} |')
    return L


def _targets(res: dict) -> list[str]:
    out = []
    for seed in res['seeds']:
        ks, K = seed['k_selection']['chosen'], seed['true_phases']
        star = seed['models'].get(f'star_K{ks}')
        arhmm = seed['models'].get(f'arhmm_K{ks}')
        out.append(f'- seed {seed["seed"]}: K chosen {ks} vs {K} true phases '
                   f'({"met" if ks == K else "not met"}); STAR strict segmentation at the chosen K '
                   f'{star["strict"]:.3f} ({"met" if star["strict"] >= 0.9 else "not met"}); '
                   f'10-step block error STAR {star["forecast_mm"][10]:.2f} mm vs ARHMM '
                   f'{arhmm["forecast_mm"][10]:.2f} mm '
                   f'({"met" if star["forecast_mm"][10] < arhmm["forecast_mm"][10] else "not met"})')
    return out


def fetch_section(res: dict) -> list[str]:
    L = ['## A robot written by others: Fetch pushing (gymnasium-robotics, MuJoCo)', '']
    if 'skipped' in res:
        return L + [f'Skipped: {res["skipped"]}.', '']
    s0 = res['seeds'][0]
    L += [f'Scripted pushes of the block in random directions, recorded into rosbag2 bags '
          f'(`star_ros/robots/fetch/`), read with `config/fetch_push.yaml`; per seed '
          f'{s0["n_train"]} training and {s0["n_test"]} held-out episodes; ground truth from the '
          f'physics (the block moves or not). K by the rule {s0["k_selection"].get("rule", "loglik")!r} '
          'of `trainer --phases auto` (BIC in brackets); STAR and the ARHMM at the K of every '
          'rule and at the true number of phases. '
          'Forecasts start every 5 steps inside each held-out episode from the filtered posterior '
          f'({res["seconds"]:.0f} s in all).', '']
    rules = rule_table(res)
    if rules:
        L += ['K by every rule (one SE; `star_ros.evaluation.k_rules`):', ''] + rules + ['']
    L += fetch_table(res) + ['', 'Targets (STAR strict >= 0.90 held out, 10-step error below the '
                             "ARHMM's, K = the number of true phases):", ''] + _targets(res) + ['']
    return L
