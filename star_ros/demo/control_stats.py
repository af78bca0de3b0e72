"""The closed-loop control study pooled over seeds: rates with intervals and paired tests.

Every seed runs the same held-out episodes (the same simulator episode and goal) for each
controller, so the comparisons pair episode by episode: the exact McNemar test on success
(only the episodes where one controller succeeds and the other fails count) and the exact
sign test on the final error.  Intervals: Wilson's 95 % interval for a rate; a percentile
bootstrap over the episodes (fixed seed, so the figure is reproducible) for the median
final error and the mean steps.  Steps to the goal count a failed episode as the episode
length (censored there), so a controller that rarely succeeds cannot look fast.  Violations
are per executed transition; every controller runs the full episode length (the scripted
policy holds still after its script), so the denominator is the same for all.
"""
from __future__ import annotations

from math import comb, sqrt

import numpy as np

__all__ = ['wilson', 'exact_binomial_p', 'mcnemar', 'sign_test', 'pool_task', 'episode_record',
           'controller_figures']

Z95 = 1.959963984540054
BOOTSTRAP = 2000


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a rate k / n (95 % by default)."""
    if n == 0:
        return float('nan'), float('nan')
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def exact_binomial_p(k: int, n: int) -> float:
    """Two-sided exact p of k successes in n fair coin flips (1 when n = 0)."""
    if n == 0:
        return 1.0
    tail = sum(comb(n, i) for i in range(0, min(k, n - k) + 1)) / 2 ** n
    return float(min(1.0, 2 * tail))


def mcnemar(a, b) -> dict:
    """Exact McNemar test of paired successes: a wins where a succeeded and b failed."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    wins, losses = int(np.sum(a & ~b)), int(np.sum(~a & b))
    return {'a_only': wins, 'b_only': losses, 'p': exact_binomial_p(wins, wins + losses)}


def sign_test(a, b, tie: float = 1e-9) -> dict:
    """Exact sign test of paired values (lower is better): where a < b, a > b, ties."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    lower, higher = int(np.sum(d < -tie)), int(np.sum(d > tie))
    return {'a_lower': lower, 'a_higher': higher, 'ties': int(d.size - lower - higher),
            'p': exact_binomial_p(lower, lower + higher)}


def _bootstrap(values, stat, seed: int = 0) -> tuple[float, float]:
    values = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    draws = [stat(values[rng.integers(0, len(values), len(values))]) for _ in range(BOOTSTRAP)]
    lo, hi = np.quantile(draws, [0.025, 0.975])
    return float(lo), float(hi)


def episode_record(outcome, max_steps: int) -> dict:
    """One closed-loop episode as plain figures; ``steps`` counts a failure as ``max_steps``."""
    return {'episode': int(outcome.episode), 'success': bool(outcome.success),
            'final_error': float(outcome.final_error),
            'steps_to_goal': outcome.steps_to_goal,
            'steps': int(outcome.steps_to_goal if outcome.success else max_steps),
            'violations': int(outcome.total_violations), 'transitions': int(len(outcome.actions)),
            'plan_ms': [float(t) for t in outcome.plan_ms]}


def controller_figures(records: list[dict]) -> dict:
    n = len(records)
    k = sum(r['success'] for r in records)
    err = [r['final_error'] for r in records]
    steps = [r['steps'] for r in records]
    viol, trans = sum(r['violations'] for r in records), sum(r['transitions'] for r in records)
    ms = [t for r in records for t in r['plan_ms']]
    return {'episodes': n, 'successes': int(k), 'success_rate': k / n if n else float('nan'),
            'success_ci95': list(wilson(k, n)),
            'final_error_median': float(np.median(err)),
            'final_error_median_ci95': list(_bootstrap(err, np.median)),
            'final_error_mean': float(np.mean(err)),
            'steps_mean': float(np.mean(steps)), 'steps_mean_ci95': list(_bootstrap(steps, np.mean)),
            'violations': int(viol), 'transitions': int(trans),
            'violations_per_transition': viol / trans if trans else float('nan'),
            'violations_ci95': list(wilson(viol, trans)),
            'plan_ms_median': float(np.median(ms)) if ms else None}


def pool_task(per_seed: dict) -> dict:
    """``per_seed[seed][controller]`` = episode records (same episodes in the same order for
    every controller) -> pooled figures per controller, per-seed success, paired tests of
    STAR-MPC against each other controller."""
    seeds = sorted(per_seed)
    names = list(per_seed[seeds[0]])
    pooled = {c: [r for s in seeds for r in per_seed[s][c]] for c in names}
    out = {'seeds': seeds, 'controllers': {c: controller_figures(pooled[c]) for c in names},
           'per_seed_success': {c: [sum(r['success'] for r in per_seed[s][c]) for s in seeds]
                                for c in names},
           'episodes_per_seed': len(per_seed[seeds[0]][names[0]]), 'paired': {}}
    ref = names[0]
    for other in names[1:]:
        a, b = pooled[ref], pooled[other]
        per_seed_better = [sum(r['success'] for r in per_seed[s][ref])
                           - sum(r['success'] for r in per_seed[s][other]) for s in seeds]
        out['paired'][other] = {
            'success': mcnemar([r['success'] for r in a], [r['success'] for r in b]),
            'final_error': sign_test([r['final_error'] for r in a], [r['final_error'] for r in b]),
            'seeds_more_successes': sum(d > 0 for d in per_seed_better),
            'seeds_fewer_successes': sum(d < 0 for d in per_seed_better)}
    return out
