"""``trainer --phases auto``: the number of phases by the one-standard-error rule over
cross-validation folds (:func:`star_ros.model.selection.one_standard_error_choice`), with
BIC printed beside it, over a candidate range."""
from __future__ import annotations

import sys

__all__ = ['choose_n_phases', 'print_choice']


def choose_n_phases(trajs, candidates, n_folds: int, model_kw: dict) -> dict:
    """CV over the episodes (folds of whole episodes) for each candidate K; the rule's
    choice.  ``model_kw``: the StarModel arguments other than ``n_phases``."""
    from star_ros.model.selection import cross_validate_n_phases, one_standard_error_choice
    if len(trajs) < 2:
        raise ValueError(f'--phases auto cross-validates over episodes and needs at least 2; '
                         f'the bags hold {len(trajs)} (pass --phases K)')
    cv = cross_validate_n_phases([(t.states, t.actions) for t in trajs], list(candidates),
                                 n_folds=n_folds, **model_kw)
    rule = one_standard_error_choice(cv.fold_loglik)
    rows = [{'n_phases': k, 'cv_loglik': cv.mean_loglik[k],
             'cv_se': rule['standard_errors'][k], 'shortfall': rule['shortfall'][k],
             'bic': cv.bic[k]} for k in candidates]
    return {'chosen': rule['chosen'], 'best_mean': rule['best_mean'],
            'best_bic': cv.best_bic_n_phases, 'rows': rows,
            'n_folds': len(next(iter(cv.fold_loglik.values())))}


def print_choice(res: dict, file=None) -> None:
    file = file or sys.stdout
    print(f'number of phases: one-SE rule over {res["n_folds"]} CV folds (the smallest K whose '
          f'held-out log-likelihood per transition is within one standard error of the best)',
          file=file)
    print('       K   CV log-lik/transition   shortfall ± SE            BIC', file=file)
    for r in res['rows']:
        mark = ' <- chosen' if r['n_phases'] == res['chosen'] else ''
        print(f'    {r["n_phases"]:>4}   {r["cv_loglik"]:>20.4f}   {r["shortfall"]:>8.4f} ± '
              f'{r["cv_se"]:<7.4f} {r["bic"]:>14.1f}{mark}', file=file)
    print(f'  chosen K = {res["chosen"]} (largest mean CV: K = {res["best_mean"]}; smallest '
          f'BIC: K = {res["best_bic"]})', file=file)
