"""The trainer's guards against garbage: non-finite values in the bags, outliers far outside
the training set's robust range, data that do not move, an EM that fails, and fitted
parameters that are absurd (``star_ros.training.screening`` holds the numbers).

Every refusal is a :class:`DataRefused` whose message is one line naming the bag, topic,
field and stamp where there is one; warnings go to stderr, one line each.
"""
from __future__ import annotations

import sys

NON_FINITE = ('refuse', 'skip')
OUTLIERS = ('refuse', 'drop-episode', 'warn')


class DataRefused(RuntimeError):
    """The training data or the fit are refused (one line)."""


def add_arguments(ap) -> None:
    ap.add_argument('--non-finite', choices=NON_FINITE, default='refuse',
                    help='messages with NaN/inf in a used field: refuse (default: one line '
                         'naming bag, topic, field and stamp) or skip them (counted)')
    ap.add_argument('--outliers', choices=OUTLIERS, default='refuse',
                    help='values more than 20 robust spreads from the training set\'s median '
                         '(docs/reliability.md): refuse (default), drop-episode (train '
                         'without the episodes that hold one) or warn (train on them)')


def check_non_finite(per_bag: list[dict], firsts: list[dict], policy: str, warn) -> None:
    """Refuse (or, ``skip``, warn about) bags whose messages held NaN/inf values.
    ``firsts``: per bag, the assembler's first skip detail per reason (may be empty)."""
    for summary, first in zip(per_bag, firsts or [{}] * len(per_bag)):
        n = summary['skipped_messages'].get('non_finite', 0)
        if not n:
            continue
        where = first.get('non_finite', '')
        text = (f'{summary["bag"]}: {n} message(s) with NaN/inf values'
                + (f' (first: {where})' if where else ''))
        if policy == 'refuse':
            raise DataRefused(f'{text}; --non-finite skip trains without them')
        warn(f'{text}: skipped (--non-finite skip)')


def _describe(spec):
    """name -> 'name (topic T, field F)' for the outlier lines."""
    channels = {c.name: c for c in (*spec.state, *spec.action)}

    def describe(name):
        c = channels.get(name)
        if c is None:
            return name
        return f'{name} (topic {c.topic}, field {c.field}{f" {c.joint}" if c.joint else ""})'
    return describe


def _decide(found, n_episodes: int, policy: str, warn) -> set:
    """The episodes to leave out after the outlier screen (``policy``: see OUTLIERS); a
    refusal raises DataRefused (one line)."""
    from star_ros.training.screening import OUTLIER_THRESHOLD
    if not found.count:
        return set()
    dims = ', '.join(f'{k} {v}' for k, v in sorted(found.per_dimension.items()))
    text = (f'{found.count} value(s) more than {OUTLIER_THRESHOLD:g} robust spreads from the '
            f'median in {len(found.episodes)} episode(s) ({dims}); first: {found.examples[0]}')
    if policy == 'refuse':
        raise DataRefused(f'{text}; a damaged bag? --outliers drop-episode trains without '
                          f'those episodes, --outliers warn on them')
    if policy == 'drop-episode':
        if len(found.episodes) >= n_episodes:
            raise DataRefused(f'{text}: no episode left (--outliers drop-episode)')
        warn(f'{text}: {len(found.episodes)} episode(s) dropped (--outliers drop-episode)')
        return set(found.episodes)
    warn(f'{text}: trained on anyway (--outliers warn)')
    return set()


def screen(trajs: list, spec, policy: str, warn) -> list:
    """The trajectories to train on after the outlier screen (``policy``: see OUTLIERS)."""
    from star_ros.training.screening import screen_outliers
    found = screen_outliers(trajs, spec.state_names, spec.action_names, _describe(spec))
    dropped = _decide(found, len(trajs), policy, warn)
    return [t for i, t in enumerate(trajs) if i not in dropped]


def screen_shards(shards, order, spec, policy: str, warn, bag_names: dict):
    """The same screen on the data of a sharded fit, where they are: (shards, order) to
    train on.  ``order``: the single-process trajectory order ``[(shard, index)]``;
    ``bag_names``: the workers' bag paths -> the bags as given (for the lines)."""
    from star_ros.training.sharded_screen import drop_episodes, screen_shards as find

    def rename(source):
        bag, sep, rest = source.rpartition('#')
        return bag_names.get(bag, bag) + sep + rest if sep else source
    found = find(shards, order, spec.state_names, spec.action_names, _describe(spec),
                 rename=rename)
    dropped = _decide(found, len(order), policy, warn)
    return drop_episodes(shards, order, sorted(dropped)) if dropped else (shards, order)


def check_motion(trajs: list) -> None:
    from star_ros.training.screening import constant_data
    if constant_data(trajs):
        raise DataRefused('every state dimension is constant over all training data (a robot '
                          'standing still? the wrong topic or field?): nothing to segment')


def fit(model, trajs, callback) -> None:
    """``model.fit``; a numerical failure on these data becomes one line."""
    import numpy as np
    from scipy.cluster.vq import ClusterError
    try:
        with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
            model.fit(trajs, callback=callback)
    except (FloatingPointError, np.linalg.LinAlgError, ClusterError, OverflowError,
            ValueError) as exc:
        raise DataRefused(f'EM failed on these data ({type(exc).__name__}: '
                          f'{" ".join(str(exc).split())}); values out of range? see '
                          f'--outliers') from None


def check_parameters(model) -> None:
    """Refuse to write a model whose fitted parameters are absurd."""
    from star_ros.training.screening import parameter_problems
    problems = parameter_problems(model.params_)
    if problems:
        raise DataRefused(f'the fitted parameters are absurd ({"; ".join(problems[:3])}); no '
                          f'model written: values out of range in the bags? see --outliers')


def warner(name: str):
    def warn(text: str) -> None:
        print(f'{name}: warning: {text}', file=sys.stderr, flush=True)
    return warn
