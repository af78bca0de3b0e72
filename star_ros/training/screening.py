"""Values screened before training, and fitted parameters checked before saving (no rclpy).

A flipped byte in a bag can turn a position of 0.3 m into 6e47 and still decode; EM then
fits it without a word.  :func:`screen_outliers` finds values far outside the robust range
of the training set, per state and action dimension over all trajectories:

    centre = median,  spread = max(1.4826 * MAD, (q99 - q1) / 10, 1e-9 * max(1, |centre|))

and a value is an outlier when ``|x - centre| > OUTLIER_THRESHOLD * spread``
(:data:`OUTLIER_THRESHOLD` = 20).  The MAD and the 1-99 % range (sample quantiles, not
interpolated: a glitch never enters them while it is under 1 % of the values) ignore a few
glitches; the range term keeps a dimension that is mostly still (a box at rest) from calling
its real motion an outlier: real data exceed the threshold only when their extreme 1 %
reach more than twice as far from the median as the whole central 98 % spans.

:func:`parameter_problems` names what is absurd in fitted parameters: non-finite entries,
entries beyond :data:`MAX_PARAMETER` in magnitude, noise covariances that are not positive
definite or have a condition number beyond :data:`MAX_CONDITION`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['MAX_CONDITION', 'MAX_PARAMETER', 'OUTLIER_THRESHOLD', 'Outliers', 'collect_outliers',
           'constant_data', 'episode_hits', 'parameter_problems', 'robust_spread',
           'screen_outliers']

OUTLIER_THRESHOLD = 20.0
MAX_PARAMETER = 1e12
MAX_CONDITION = 1e14


@dataclass
class Outliers:
    """Values beyond the threshold: count per dimension, the episodes that hold any, and
    the first few as text (``name (topic field) = value at stamp S ns in SOURCE``)."""

    count: int = 0
    per_dimension: dict = field(default_factory=dict)
    episodes: set = field(default_factory=set)
    examples: list = field(default_factory=list)


def robust_spread(centre, mad, lo, hi) -> np.ndarray:
    """The spread of the module docstring from the median, the MAD and the 1 % / 99 %
    sample quantiles (per column)."""
    return np.maximum.reduce([1.4826 * mad, (hi - lo) / 10.0,
                              1e-9 * np.maximum(1.0, np.abs(centre))])


def _robust(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, spread) per column of ``x (N, d)``."""
    centre = np.median(x, axis=0)
    mad = np.median(np.abs(x - centre), axis=0)
    lo, hi = np.quantile(x, [0.01, 0.99], axis=0, method='inverted_cdf')   # no interpolation
    return centre, robust_spread(centre, mad, lo, hi)


def episode_hits(x: np.ndarray, stamps, source: str, centre, spread,
                 threshold: float = OUTLIER_THRESHOLD, n_examples: int = 3) -> dict | None:
    """The outliers of one episode's ``x (rows, d)`` (states or actions), computed where the
    data are (in a shard too): None, or their count, the count per column and the first
    ``n_examples`` as ``(row, column, value, stamp ns)`` in row-major order."""
    with np.errstate(over='ignore', invalid='ignore'):
        bad = np.abs(x - centre) > threshold * spread
    if not bad.any():
        return None
    rows, cols = np.nonzero(bad)
    first = [(int(t), int(j), float(x[t, j]), int(stamps[t]))
             for t, j in zip(rows[:n_examples], cols[:n_examples])]
    return {'count': int(rows.size), 'per_column': np.bincount(cols, minlength=x.shape[1]).tolist(),
            'first': first, 'source': source}


def collect_outliers(hits: dict, stats: dict, names: dict, describe=lambda name: name,
                     n_examples: int = 3) -> Outliers:
    """:class:`Outliers` from the :func:`episode_hits` of every episode in the training
    order, ``hits[what]`` for ``what`` in states, actions (``stats[what]``: centre, spread;
    ``names[what]``: the dimension names): the same result however the data were split."""
    out = Outliers()
    for what in ('states', 'actions'):
        centre, spread = stats.get(what, (None, None))
        for i, h in enumerate(hits.get(what, ())):
            if h is None:
                continue
            out.episodes.add(i)
            out.count += h['count']
            for j, c in enumerate(h['per_column']):
                if c:
                    name = names[what][j]
                    out.per_dimension[name] = out.per_dimension.get(name, 0) + c
            for _, j, value, stamp in h['first'][:max(0, n_examples - len(out.examples))]:
                out.examples.append(
                    f'{describe(names[what][j])} = {value:.6g} at stamp {stamp} ns in '
                    f'{h["source"]} (median {centre[j]:.6g}, spread {spread[j]:.3g})')
    return out


def screen_outliers(episodes, state_names, action_names, describe=lambda name: name,
                    threshold: float = OUTLIER_THRESHOLD, n_examples: int = 3) -> Outliers:
    """Outliers of ``episodes`` (objects with ``states (T+1, n)``, ``actions (T, m)``,
    ``stamps (T+1,)`` and ``source``); ``describe(name)`` names a dimension's topic and
    field for the examples.  The sharded trainer gets the same from its shards
    (:func:`star_ros.training.sharded_screen.screen_shards`)."""
    hits, stats = {}, {}
    names = {'states': list(state_names), 'actions': list(action_names)}
    for what in ('states', 'actions'):
        arrays = [np.asarray(getattr(e, what), dtype=float) for e in episodes]
        if not arrays or not names[what]:
            continue
        with np.errstate(over='ignore', invalid='ignore'):
            stats[what] = _robust(np.concatenate(arrays))
        hits[what] = [episode_hits(x, e.stamps, e.source, *stats[what], threshold, n_examples)
                      for e, x in zip(episodes, arrays)]
    return collect_outliers(hits, stats, names, describe, n_examples)


def constant_data(episodes) -> bool:
    """True if no state dimension varies over all ``episodes`` (nothing moves)."""
    states = np.concatenate([np.asarray(e.states, dtype=float) for e in episodes])
    span = states.max(0) - states.min(0)
    return bool(np.all(span <= 1e-12 * np.maximum(1.0, np.abs(states).max(0))))


def parameter_problems(params) -> list[str]:
    """What is absurd in fitted StarParams (empty if nothing): one phrase each."""
    problems = []
    for name, value in params.arrays().items():
        a = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(a)):
            problems.append(f'{name} has non-finite entries')
        elif a.size and np.abs(a).max() > MAX_PARAMETER:
            problems.append(f'{name} has an entry of {np.abs(a).max():.3g} (beyond '
                            f'{MAX_PARAMETER:g})')
    Sigma = np.asarray(params.Sigma, dtype=float)
    if np.all(np.isfinite(Sigma)):
        for k, S in enumerate(Sigma):
            w = np.linalg.eigvalsh(0.5 * (S + S.T))
            if w.min() <= 0:
                problems.append(f'Sigma of phase {k} is not positive definite')
            elif w.max() / w.min() > MAX_CONDITION:
                problems.append(f'Sigma of phase {k} has condition number '
                                f'{w.max() / w.min():.3g} (beyond {MAX_CONDITION:g})')
    return problems
