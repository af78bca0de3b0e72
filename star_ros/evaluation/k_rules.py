"""Rules that choose the number of phases K from a table of cross-validated scores
(:func:`.k_scores.cross_validate_scores`).

Every rule is the one-standard-error rule: the smallest K whose score falls short of the
best K's by no more than one standard error of that shortfall, the shortfall paired over
the same units (CV folds, or held-out episodes: each episode is held out once, in the same
fold for every K, so its difference between two K removes what no K explains about it).
The rules differ in the score and the units:

``loglik``
    held-out log-likelihood per transition, SE over the folds (the earlier default:
    ``cross_validate_n_phases`` + ``one_standard_error_choice`` choose alike).
``loglik-episodes``
    the same score, SE over held-out episodes.
``forecast``
    the held-out multi-step forecast error (mean over horizons 1..H of each predicted
    dimension's squared error in units of its variance over the data), SE over held-out
    episodes, lower is better.  A phase that only models another noise level leaves the
    mean forecast where it was, so it does not buy a lower error; a phase with other
    dynamics does.
``forecast-folds``
    the same error, SE over the folds.
``loglik-plausible``
    ``loglik`` among the K whose fit on all episodes has no implausible phase
    (:func:`~star_ros.model.describe.implausible_phases`); all K if every one has one.
``loglik-and-forecast`` (the default until the gain floor)
    the smaller of the ``loglik`` and the ``forecast`` choice: a phase is kept only if it
    earns its place on both scores, in the held-out density and in the held-out mean
    forecast.  A phase that only describes another noise level (or another condition of
    whole episodes with the same mean motion) passes the first and not the second; a phase
    that only makes the mean forecast of a misspecified model better passes the second and
    not the first.
``loglik-gain`` (the default)
    ``loglik`` with a floor on what counts as a shortfall: the smallest K whose held-out
    log-likelihood is within one SE of the best *or* within :data:`GAIN_FRACTION` (10 %) of
    the gain the best K makes over the smallest candidate (K = 1), whichever is larger.  A
    paired SE shrinks with the number of transitions, so with a few thousand of them a
    phase that describes a small, consistent detail (on Fetch: one push direction's slightly
    other block gain, 2--4 % of what the contact phase explains) is "significant" on every
    fold; the floor asks instead whether it matters next to what phases explain on this
    robot, in the robot's own units of held-out nats, so no robot needs a constant of its
    own.  Measured on every robot and seed the project has, with what it gets wrong:
    docs/your_robot.md.
"""
from __future__ import annotations

__all__ = ['RULES', 'DEFAULT_RULE', 'GAIN_FRACTION', 'CV_RESTARTS', 'one_standard_error', 'choose', 'choose_all']

RULES = {
    'loglik': 'held-out log-likelihood per transition, one SE over the CV folds',
    'loglik-episodes': 'held-out log-likelihood per transition, one SE over held-out episodes',
    'forecast': 'held-out multi-step forecast error, one SE over held-out episodes',
    'forecast-folds': 'held-out multi-step forecast error, one SE over the CV folds',
    'loglik-plausible': 'the loglik rule among the K without an implausible phase',
    'loglik-and-forecast': 'the smaller K of the loglik and the forecast rule: a phase must '
                           'earn its place on both',
    'loglik-gain': 'held-out log-likelihood per transition over the CV folds, a shortfall '
                   'under 10 % of the best K\'s gain over K = 1 counting as none',
}
DEFAULT_RULE = 'loglik-gain'
#: ``loglik-gain``: a K whose shortfall is below this fraction of the best K's gain over the
#: smallest candidate is as good as the best
GAIN_FRACTION = 0.1
#: EM starts of every CV fit the rules are measured with (the trainer's --phases-restarts)
CV_RESTARTS = 3

_SCORES = {'loglik': ('fold_loglik', True), 'loglik-episodes': ('episode_loglik', True),
           'forecast': ('episode_forecast', False), 'forecast-folds': ('fold_forecast', False),
           'loglik-plausible': ('fold_loglik', True), 'loglik-gain': ('fold_loglik', True)}


def one_standard_error(scores: dict, larger_is_better: bool = True,
                       gain_fraction: float = 0.0, allowed=None) -> dict:
    """The paired one-SE rule over a score table.

    Parameters
    ----------
    scores : dict
        K -> per-unit scores (folds or episodes), the same units in the same order for every
        K.  A unit that is NaN for any K (e.g. an episode shorter than the forecast
        horizon) is left out for all.
    larger_is_better : bool
        True for a log-likelihood, False for an error.
    gain_fraction : float
        A shortfall no larger than this fraction of the best K's gain over the smallest
        candidate K counts as none, even where it exceeds one SE (0: the plain rule).
    allowed : iterable of int, optional
        The K that may be chosen (default: every K of ``scores``).  The others still count as
        the best or as the smallest K of the gain: the trainer scores K = 1 as the gain's
        reference when the user's range starts above it.

    Returns
    -------
    dict
        ``chosen`` (the smallest K within one SE of the best), ``best`` (K of the best mean),
        ``means``, ``shortfall`` (K -> how much worse than the best, >= 0) and
        ``standard_errors`` (K -> SE of that shortfall over the units), ``n_units``,
        ``tolerance`` (K -> the shortfall allowed: the larger of its SE and the gain floor).
    """
    import numpy as np          # here: the trainer's --help reads RULES without numpy
    ks = sorted(int(k) for k in scores)
    X = np.array([np.asarray(scores[k], dtype=float) for k in ks])     # (n_K, units)
    if not larger_is_better:
        X = -X
    keep = np.all(np.isfinite(X), axis=0)
    if not keep.any():
        raise ValueError('one_standard_error: no unit has a score for every K')
    X = X[:, keep]
    means = X.mean(1)
    b = int(np.argmax(means))
    d = X[b][None] - X                                                   # (n_K, units) >= 0 on average
    n = X.shape[1]
    se = d.std(1, ddof=1) / np.sqrt(n) if n > 1 else np.zeros(len(ks))
    short = d.mean(1)
    floor = float(gain_fraction) * max(short[0], 0.0)     # the best K's gain over the smallest
    tol = np.maximum(se, floor)
    allowed = set(ks if allowed is None else (int(k) for k in allowed))
    within = [k for i, k in enumerate(ks) if short[i] <= tol[i] and k in allowed]
    # every allowed K short of the best by more than its tolerance: the allowed K nearest it
    chosen = min(within) if within else min((k for k in ks if k in allowed),
                                            key=lambda k: short[ks.index(k)])
    sign = 1.0 if larger_is_better else -1.0
    return {'chosen': int(chosen), 'best': ks[b], 'n_units': int(n),
            'means': {k: float(sign * means[i]) for i, k in enumerate(ks)},
            'shortfall': {k: float(short[i]) for i, k in enumerate(ks)},
            'standard_errors': {k: float(se[i]) for i, k in enumerate(ks)},
            'tolerance': {k: float(tol[i]) for i, k in enumerate(ks)}}


def _plausible(table: dict) -> list[int]:
    ok = [int(k) for k, flags in table['implausible'].items() if not flags]
    return ok or [int(k) for k in table['implausible']]


def choose(table: dict, rule: str = DEFAULT_RULE) -> dict:
    """K by one of :data:`RULES` on a :func:`~.k_scores.cross_validate_scores` table;
    :func:`one_standard_error`'s result plus ``rule`` and ``candidates`` (the K it chose
    among)."""
    if rule not in RULES:
        raise ValueError(f'unknown K rule {rule!r}; one of {", ".join(RULES)}')
    if rule == 'loglik-and-forecast':
        ll, fc = choose(table, 'loglik'), choose(table, 'forecast')
        res = dict(ll if ll['chosen'] <= fc['chosen'] else fc)
        res.update(rule=rule, chosen=min(ll['chosen'], fc['chosen']), loglik=ll, forecast=fc)
        return res
    key, larger = _SCORES[rule]
    scores = {int(k): v for k, v in table[key].items()}
    if rule == 'loglik-plausible':
        allowed = _plausible(table)
        scores = {k: v for k, v in scores.items() if k in allowed}
    allowed = table.get('choose_from') or sorted(scores)
    res = one_standard_error(scores, larger, GAIN_FRACTION if rule == 'loglik-gain' else 0.0,
                             allowed=[k for k in allowed if k in scores])
    res.update(rule=rule, candidates=sorted(int(k) for k in allowed if k in scores))
    return res


def choose_all(table: dict) -> dict:
    """rule -> chosen K, for every rule (the table printed beside the choice)."""
    return {rule: choose(table, rule)['chosen'] for rule in RULES}
