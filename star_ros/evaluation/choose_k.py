"""``trainer --phases auto``: the number of phases by a declared one-standard-error rule
(``--phases-rule``, :mod:`.k_rules`) over cross-validation of the episodes, every rule's
choice and BIC printed beside it, over a candidate range."""
from __future__ import annotations

import sys

from .k_rules import DEFAULT_RULE, GAIN_FRACTION, RULES, choose, choose_all

__all__ = ['choose_n_phases', 'print_choice']


def choose_n_phases(trajs, candidates, n_folds: int, model_kw: dict, rule: str = DEFAULT_RULE,
                    horizon: int = 10) -> dict:
    """CV over the episodes (folds of whole episodes) for each candidate K; ``rule``'s
    choice, every rule's, and one row per K.  ``model_kw``: the StarModel arguments other
    than ``n_phases`` (its ``n_restarts`` is every CV fit's); ``horizon``: the forecast rules'
    horizon in steps.  K = 1 is scored too when the candidates start above it: it is the
    reference of the ``loglik-gain`` rule's floor, not a choice (its row says so)."""
    from .k_scores import cross_validate_scores
    if len(trajs) < 2:
        raise ValueError(f'--phases auto cross-validates over episodes and needs at least 2; '
                         f'the bags hold {len(trajs)} (pass --phases K)')
    if rule not in RULES:
        raise ValueError(f'--phases-rule: unknown rule {rule!r}; one of {", ".join(RULES)}')
    candidates = [int(k) for k in candidates]
    fitted = sorted({1, *candidates})
    table = cross_validate_scores([(t.states, t.actions) for t in trajs], fitted,
                                  n_folds=n_folds, horizon=horizon, model_kw=model_kw)
    table['choose_from'] = candidates
    res = choose(table, rule)
    ll, fc = choose(table, 'loglik'), choose(table, 'forecast')
    rows = [{'n_phases': k, 'cv_loglik': ll['means'][k], 'loglik_shortfall': ll['shortfall'][k],
             'loglik_se': ll['standard_errors'][k], 'forecast_error': fc['means'][k],
             'forecast_shortfall': fc['shortfall'][k], 'forecast_se': fc['standard_errors'][k],
             'bic': float(table['bic'][k]),
             'implausible': [f['phase'] for f in table['implausible'][k]],
             'reference_only': k not in candidates} for k in fitted]
    bics = {int(k): float(v) for k, v in table['bic'].items()}
    return {'rule': rule, 'chosen': res['chosen'], 'best_mean': res['best'],
            'by_rule': choose_all(table), 'best_bic': min(bics, key=bics.get), 'rows': rows,
            'n_folds': table['n_folds'], 'horizon': int(horizon),
            'restarts': int(model_kw.get('n_restarts', 1))}


def print_choice(res: dict, file=None) -> None:
    """The candidate table: per K the two scores' means, shortfalls from the best and their
    SE, BIC and the implausible phases of a fit on all episodes; then each rule's choice."""
    file = file or sys.stdout
    within = ('within one standard error of the best' if res['rule'] != 'loglik-gain' else
              f'within one standard error of the best or {GAIN_FRACTION:.0%} of its gain')
    print(f'number of phases: rule {res["rule"]!r} ({RULES[res["rule"]]}; the smallest K '
          f'{within}), {res["n_folds"]} CV folds of '
          f'{res.get("restarts", 1)} EM start(s) each, forecasts {res["horizon"]} steps ahead',
          file=file)
    print('       K   CV log-lik/tr   shortfall ± SE (folds)   forecast err   shortfall ± SE '
          '(episodes)            BIC   implausible', file=file)
    for r in res['rows']:
        mark = (' <- chosen' if r['n_phases'] == res['chosen'] else
                ' (reference of the gain, not a candidate)' if r.get('reference_only') else '')
        flags = ','.join(map(str, r['implausible'])) or '-'
        # the forecast error is relative (units of each dimension's variance): significant
        # digits, not decimals, or a difference of 1e-5 reads as none
        line = (f'    {r["n_phases"]:>4}   {r["cv_loglik"]:>13.4f}   {r["loglik_shortfall"]:>9.4f} ± '
                f'{r["loglik_se"]:<11.4f}   {r["forecast_error"]:>12.4g}   '
                f'{r["forecast_shortfall"]:>9.3g} ± {r["forecast_se"]:<14.3g} {r["bic"]:>14.1f}   '
                f'{flags:<11}{mark}')
        print(line.rstrip(), file=file)
    others = ', '.join(f'{k} {v}' for k, v in res['by_rule'].items())
    print(f'  chosen K = {res["chosen"]} by {res["rule"]!r} (every rule: {others}; smallest '
          f'BIC: K = {res["best_bic"]})', file=file)
