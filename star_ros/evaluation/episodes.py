"""Bags -> episodes with their labels (the labels topic of the bags, or a side file), for
the trainer and ``evaluate`` alike; one progress line per bag on stderr."""
from __future__ import annotations

import sys
from pathlib import Path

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


def _one_bag(path, spec, args, prog):
    from star_ros import bags as bagstore
    from star_ros.assembler import load_bag
    try:
        res = load_bag(path, spec, min_transitions=args.min_transitions,
                       allow_partial=args.allow_partial)
    except bagstore.BagError as exc:
        from star_ros.nodes.runtime import one_line
        raise InputError(one_line(exc)) from None
    summary = {'bag': str(Path(path).resolve()), 'episodes': len(res.episodes),
               'transitions': int(sum(e.T for e in res.episodes)),
               'dropped_steps': res.stats['dropped_steps'],
               'skipped_messages': res.stats['skipped_messages']}
    if res.first_skipped:                   # where the first bad message of each kind was
        summary['first_skipped'] = dict(res.first_skipped)
    if not args.quiet:
        skipped = sum(res.stats['skipped_messages'].values()) + \
            sum(res.stats['dropped_steps'].values())
        print(f'{prog}: {path}: {len(res.episodes)} episode(s), {summary["transitions"]} '
              f'transitions' + (f', {skipped} skipped ({res.stats["dropped_steps"]} '
                                f'{res.stats["skipped_messages"]})' if skipped else ''),
              file=sys.stderr, flush=True)
    return res.episodes, summary


def read_episodes(bags, spec, args, prog: str):
    """(episodes, per-bag summaries, label names).  ``args``: ``min_transitions``,
    ``allow_partial``, ``quiet``, ``labels_file`` (or None) and ``labels_match``."""
    trajs, per_bag = [], []
    for b in bags:
        eps, summary = _one_bag(b, spec, args, prog)
        trajs.extend(eps)
        per_bag.append(summary)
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
