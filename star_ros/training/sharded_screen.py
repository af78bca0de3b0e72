"""The trainer's value screen over shards: the same outliers as the single-process screen
(:func:`star_ros.training.screening.screen_outliers`) with the data left where they are.

The screen needs the median, the 1 % / 99 % sample quantiles and the median absolute
deviation of every state and action dimension over all the training data.  They are order
statistics, and an order statistic is found exactly from counts alone: bisect over the
float64 values in their bit order (:func:`_key`, 64 halvings at most) asking every shard
how many of its values lie at or below each candidate (:meth:`ShardValues.count_at_most`).
So only counts travel, the statistics equal NumPy's to the bit (``np.median``: the mean of
the two middle values; ``np.quantile(method='inverted_cdf')``: one order statistic), each
shard then finds its own outliers against them (:func:`~.screening.episode_hits`), and the
driver lists them in the single-process trajectory order (``order``) with
:func:`~.screening.collect_outliers`: the same counts, episodes and one-line examples.
"""
from __future__ import annotations

import numpy as np

from .screening import OUTLIER_THRESHOLD, Outliers, collect_outliers, episode_hits, robust_spread
from .sharded import call_all

__all__ = ['ShardValues', 'drop_episodes', 'order_statistics', 'screen_shards']

WHAT = ('states', 'actions')
_LOW = np.int64(0x7FFFFFFFFFFFFFFF)


def _key(v: np.ndarray) -> np.ndarray:
    """float64 -> int64 in the same order (negative floats' bits reversed)."""
    i = np.ascontiguousarray(v, dtype=np.float64).view(np.int64)
    return i ^ ((i >> 63) & _LOW)


def _value(k: np.ndarray) -> np.ndarray:
    """The inverse of :func:`_key`."""
    k = np.asarray(k, dtype=np.int64)
    return (k ^ ((k >> 63) & _LOW)).view(np.float64)


class ShardValues:
    """One shard's state and action values (all its episodes, rows stacked), sorted per
    column for counting; ``episodes`` are ``(states, actions, stamps, source)``."""

    def __init__(self, episodes):
        self.episodes = list(episodes)
        self._sorted = {}
        for w, what in enumerate(WHAT):
            arrays = [np.asarray(e[w], dtype=float) for e in self.episodes]
            x = np.concatenate(arrays) if arrays else np.zeros((0, 0))
            self._sorted[what] = (x, np.sort(x, axis=0))
        self._deviations = {}

    def extent(self, what: str):
        """(rows, column minima, column maxima); minima/maxima None without rows."""
        s = self._sorted[what][1]
        return (s.shape[0], s[0], s[-1]) if s.shape[0] else (0, None, None)

    def count_at_most(self, what: str, thresholds, centre=None) -> np.ndarray:
        """``counts[j, q]``: values of column j at most ``thresholds[j, q]`` (with ``centre``:
        absolute deviations ``|x - centre[j]|``, computed as the single-process screen does)."""
        s = self._sorted[what][1]
        if centre is not None:
            key = np.asarray(centre, dtype=float).tobytes()
            if key not in self._deviations:
                x = self._sorted[what][0]
                with np.errstate(over='ignore', invalid='ignore'):
                    self._deviations = {key: np.sort(np.abs(x - np.asarray(centre)), axis=0)}
            s = self._deviations[key]
        t = np.asarray(thresholds, dtype=float)
        return np.array([np.searchsorted(s[:, j], t[j], side='right') for j in range(t.shape[0])],
                        dtype=np.int64).reshape(t.shape)

    def hits(self, what: str, centre, spread, threshold: float, n_examples: int) -> list:
        """:func:`~.screening.episode_hits` of each of this shard's episodes."""
        w = WHAT.index(what)
        return [episode_hits(np.asarray(e[w], dtype=float), e[2], e[3], centre, spread,
                             threshold, n_examples) for e in self.episodes]


def order_statistics(count, n_columns: int, ranks, lo, hi) -> np.ndarray:
    """``out[j, q]``: the value of 0-based rank ``ranks[q]`` in column j, given
    ``count(thresholds (n_columns, len(ranks))) -> counts`` of values at most each threshold
    (over all shards) and the columns' minima ``lo`` and maxima ``hi``."""
    want = np.broadcast_to(np.asarray(ranks, dtype=np.int64) + 1, (n_columns, len(ranks)))
    a = np.broadcast_to(_key(np.asarray(lo, dtype=float))[:, None], want.shape).copy()
    b = np.broadcast_to(_key(np.asarray(hi, dtype=float))[:, None], want.shape).copy()
    while np.any(a < b):        # smallest key whose value has `want` values at or below it
        mid = (a >> 1) + (b >> 1) + (a & b & 1)          # no int64 overflow
        enough = count(_value(mid)) >= want
        b = np.where(enough, mid, b)
        a = np.where(enough, a, mid + 1)
    return _value(a) + 0.0      # -0.0 -> 0.0


def _median_ranks(n: int) -> list[int]:
    return [(n - 1) // 2, n // 2]


def _quantile_rank(n: int, q: float) -> int:
    """The 0-based rank ``np.quantile(..., method='inverted_cdf')`` takes (asked of NumPy)."""
    return int(np.quantile(np.arange(n), q, method='inverted_cdf'))


def _summed(shards, method: str, *args):
    parts = call_all(shards, method, *args)
    return sum(parts[1:], parts[0])


def _robust_stats(shards, what: str):
    """(centre, spread) of ``what`` over all shards, equal to the single-process ones."""
    extents = [e for e in call_all(shards, 'screen_extent', what) if e[0]]
    n = sum(e[0] for e in extents)
    lo = np.min([e[1] for e in extents], axis=0)
    hi = np.max([e[2] for e in extents], axis=0)
    d = lo.shape[0]
    ranks = [*_median_ranks(n), _quantile_rank(n, 0.01), _quantile_rank(n, 0.99)]
    stats = order_statistics(lambda t: _summed(shards, 'screen_count', what, t), d, ranks,
                             lo, hi)
    with np.errstate(over='ignore', invalid='ignore'):
        # as np.median: the middle value, or the mean of the two middle values
        centre = np.where(stats[:, 0] == stats[:, 1], stats[:, 1], np.mean(stats[:, :2], axis=1))
        dev_hi = np.abs(np.maximum(hi - centre, centre - lo))
    dev = order_statistics(lambda t: _summed(shards, 'screen_count', what, t, centre), d,
                           _median_ranks(n), np.zeros(d), dev_hi)
    with np.errstate(over='ignore', invalid='ignore'):
        mad = np.where(dev[:, 0] == dev[:, 1], dev[:, 1], np.mean(dev, axis=1))
        return centre, robust_spread(centre, mad, stats[:, 2], stats[:, 3])


def screen_shards(shards, order, state_names, action_names, describe=lambda name: name,
                  threshold: float = OUTLIER_THRESHOLD, n_examples: int = 3,
                  rename=lambda source: source) -> Outliers:
    """The outliers of the shards' data, as :func:`~.screening.screen_outliers` finds them
    on the trajectories in ``order`` (``[(shard, index in the shard)]``, the single-process
    order; ``Outliers.episodes`` are positions in it).  ``rename(source)``: the episode's
    name in the examples (the bag as the user gave it)."""
    names = {'states': list(state_names), 'actions': list(action_names)}
    hits, stats = {}, {}
    for what in WHAT:
        if not names[what]:
            continue
        stats[what] = _robust_stats(shards, what)
        per_shard = call_all(shards, 'screen_hits', what, *stats[what], threshold, n_examples)
        hits[what] = [per_shard[s][i] for s, i in order]
        for h in hits[what]:
            if h is not None:
                h['source'] = rename(h['source'])
    return collect_outliers(hits, stats, names, describe, n_examples)


def drop_episodes(shards, order, positions) -> tuple[list, list]:
    """(shards, order) without the trajectories at ``positions`` of ``order`` (``--outliers
    drop-episode``); a shard left without any is left out."""
    gone = {order[p] for p in positions}
    by_shard = [sorted(i for s, i in gone if s == k) for k in range(len(shards))]
    pending = [s.drop_episodes(d) for s, d in zip(shards, by_shard)]    # actors: in parallel
    left = [p.result() if hasattr(p, 'result') else p for p in pending]
    renumber = [{} for _ in shards]
    for k, dropped in enumerate(by_shard):
        kept = [i for i in range(left[k] + len(dropped)) if i not in set(dropped)]
        renumber[k] = {old: new for new, old in enumerate(kept)}
    alive = [k for k in range(len(shards)) if left[k]]
    index = {k: n for n, k in enumerate(alive)}
    new_order = [(index[s], renumber[s][i]) for s, i in order if (s, i) not in gone]
    return [shards[k] for k in alive], new_order
