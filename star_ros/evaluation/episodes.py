"""Bags -> episodes with their labels (the labels topic of the bags, or a side file), for
the trainer and ``evaluate`` alike; one progress line per bag on stderr."""
from __future__ import annotations

import sys

import numpy as np

__all__ = ['InputError', 'attach_file_labels', 'label_names_of', 'read_episodes']


class InputError(RuntimeError):
    """A bag or labels file that cannot be used (one line, naming it)."""


def label_names_of(spec, table=None) -> list[str]:
    """Label number -> name: the labels file's (which start with the spec's), else the
    spec's ``model.phase_names``, else none."""
    if table is not None:
        return list(table.names)
    return list(spec.phase_names or [])


def attach_file_labels(episodes, table, rule: str, tolerance_ns: int) -> int:
    """Set each episode's ``labels`` (T,) from the table (-1: no label for that step);
    returns the number of steps left unlabelled."""
    from .labels_file import labels_at_steps
    missing = 0
    for ep in episodes:
        lab = labels_at_steps(table, np.asarray(ep.stamps)[:-1], rule, tolerance_ns)
        missing += int((lab < 0).sum())
        ep.labels = lab if (lab >= 0).any() else None
    return missing


def _read_bags(bags, spec, args, prog):
    """(episodes, per-bag summaries) in bag order, read by ``args.threads`` processes when
    there are many bags (:mod:`.bag_pool`); a progress bar on a terminal, else one line per
    bag (nothing with ``args.quiet``)."""
    from star_ros.model.parallel import resolve_threads
    from .bag_pool import ProgressBar, bag_line, bag_summary, read_bags
    trajs, per_bag = [], []
    task = getattr(args, 'task', None) or spec      # a path the pool's workers can load
    bar = ProgressBar(f'{prog}: reading bags', len(bags), args.quiet)
    try:
        for b, eps, stats in read_bags(bags, task, args.min_transitions, args.allow_partial,
                                       resolve_threads(getattr(args, 'threads', None))):
            if eps is None:
                raise InputError(stats.splitlines()[0] if stats else f'{b}: unreadable bag')
            trajs.extend(eps)
            per_bag.append(bag_summary(b, eps, stats))
            line, skipped = bag_line(b, per_bag[-1])
            if skipped or not bar.enabled:
                bar.note(f'{prog}: {line}')
            bar.update()
    finally:
        bar.close()
    return trajs, per_bag


def read_episodes(bags, spec, args, prog: str):
    """(episodes, per-bag summaries, label names).  ``args``: ``min_transitions``,
    ``allow_partial``, ``quiet``, ``labels_file`` (or None) and ``labels_match``."""
    trajs, per_bag = _read_bags(bags, spec, args, prog)
    table = None
    if getattr(args, 'labels_file', None):
        from .labels_file import LabelsFileError, read_labels_file
        try:
            table = read_labels_file(args.labels_file, spec.phase_names)
        except LabelsFileError as exc:
            raise InputError(str(exc)) from None
        tol = int(round(spec.tolerance * 1e9))
        missing = attach_file_labels(trajs, table, args.labels_match, tol)
        total = int(sum(t.T for t in trajs))
        if not args.quiet or missing == total:
            print(f'{prog}: {args.labels_file}: {len(table.values)} labels, matched '
                  f'({args.labels_match}) to {total - missing} of {total} steps'
                  + (' -- no step matched: are the stamps those of the bags (ns)?'
                     if missing == total else ''), file=sys.stderr, flush=True)
    return trajs, per_bag, label_names_of(spec, table)
