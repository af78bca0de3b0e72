"""The trainer's report of the learned phases (B, transition weights, accuracy) and their
names: from the labels when there are any (phases reordered to best
match them, named by majority vote, the confusion printed), otherwise neutral names and a
description of each phase; the spec's ``phase_names`` only by a rule the user asks for.
Implausible phases are warned about either way."""
from __future__ import annotations

import sys

import numpy as np

from star_ros.evaluation.phases import (describe_phases, names_by_majority, print_confusion,
                                        print_descriptions, viterbi_paths, warn_implausible)
from star_ros.model.scores import confusion, hungarian_mapping

__all__ = ['PhaseNamingError', 'name_phases', 'print_accuracy', 'print_report']


class PhaseNamingError(ValueError):
    pass


def _label_confusion(model, labelled, n_labels: int) -> np.ndarray:
    true = np.concatenate([np.asarray(t.labels) for t in labelled])
    pred = np.concatenate(viterbi_paths(model, labelled))
    return confusion(true, pred, model.n_phases, max(n_labels, int(true.max()) + 1, 1))


def _from_labels(model, labelled, label_names, align: bool, file) -> tuple[list, bool]:
    """Names by majority vote (after reordering so phase i matches label i when ``align``)."""
    C = _label_confusion(model, labelled, len(label_names))
    aligned = False
    if align:
        L = C.shape[1]
        match = hungarian_mapping(C)
        order = sorted(range(model.n_phases), key=lambda k: match[k] if match[k] >= 0 else L + k)
        if order != list(range(model.n_phases)):
            model.permute_phases(order)
            C = C[order]
        aligned = True
    labels = list(label_names) + [f'label_{j}' for j in range(len(label_names), C.shape[1])]
    names = names_by_majority(C, labels)
    print(f'  phase names from the labels (majority vote per learned phase'
          f'{"; phases ordered to match the labels one-to-one" if aligned else ""}):', file=file)
    print_confusion(C, names, labels, file=file)
    return names, aligned


def _without_labels(model, spec, args, prog: str, file) -> list[str]:
    K = model.n_phases
    if args.phase_names:
        names = [s.strip() for s in args.phase_names.split(',')]
        if len(names) != K:
            raise PhaseNamingError(f'--phase-names: {len(names)} names for {K} phases')
        print(f'{prog}: note: --phase-names attached in the fitted order (phase 0 is the one '
              f'that occurs first in time); check them against the descriptions below',
              file=sys.stderr)
        return names
    if args.name_phases == 'by-order':
        names = spec.phase_names
        if not names or len(names) != K:
            raise PhaseNamingError(f'--name-phases by-order: the spec names '
                                   f'{len(names or [])} phases, the model has {K}')
        print(f'{prog}: warning: the spec\'s phase_names are attached by time order (the '
              f'phase occurring first is {names[0]!r}, ...), not by what the phases do: check '
              f'them against the descriptions below', file=sys.stderr)
        return list(names)
    if spec.phase_names and args.name_phases is None:
        print(f'{prog}: note: no labels, so the spec\'s phase_names are not attached (phases '
              f'are named phase_0..phase_{K - 1}); --name-phases by-order attaches them in '
              f'time order, or train with labels (--labels-file)', file=sys.stderr)
    return [f'phase_{k}' for k in range(K)]


def name_phases(model, trajs, spec, args, label_names, prog: str, file=None) -> dict:
    """Decide, print and set the model's phase names; returns ``{'names', 'aligned',
    'rule', 'descriptions', 'implausible'}``."""
    file = file or sys.stdout
    labelled = [t for t in trajs if t.labels is not None]
    use_labels = labelled and args.name_phases in (None, 'labels') and not args.phase_names
    if args.name_phases == 'labels' and not labelled:
        raise PhaseNamingError('--name-phases labels: no labelled episode (labels topic or '
                               '--labels-file)')
    if use_labels:
        names, aligned = _from_labels(model, labelled, label_names, not args.no_align_labels, file)
        rule = 'labels'
    else:
        names, aligned = _without_labels(model, spec, args, prog, file), False
        rule = 'given' if args.phase_names else (args.name_phases or 'neutral')
    model.phase_names = names
    rows = describe_phases(model, trajs, spec.state_names)
    print_descriptions(rows, names, file=file)
    flagged = warn_implausible(model, trajs, names, prog)
    return {'names': names, 'aligned': aligned, 'rule': rule, 'descriptions': rows,
            'implausible': flagged}


def print_report(model, spec, trajs, phase_names, file=None) -> dict:
    """Per-phase B, largest transition weights and phase occupancy; returns the numbers.
    ``trajs`` None (a distributed fit: the data stayed on the workers): the occupancy of
    the training summary."""
    from star_ros.model.describe import transition_drivers
    file = file or sys.stdout
    p = model.params_
    B = np.asarray(p.B)
    K = B.shape[0]
    if trajs is None:
        occ = np.asarray(model.training_summary_['phase_occupancy'])
    else:
        occ = np.concatenate(model.predict_proba(list(trajs))).sum(0)
    occ = occ / occ.sum()
    out = {'phases': []}
    print(f'\nlearned {K} phases ({p.kind}, features {", ".join(map(str, spec.features))}):',
          file=file)
    for k in range(K):
        print(f'  phase {k} {phase_names[k]!r}: occupancy {occ[k]:.1%}', file=file)
        print('    B (rows: state, cols: ' + ', '.join(spec.action_names) + ')', file=file)
        for i, s in enumerate(spec.state_names):
            print(f'      {s:>18}: ' + ' '.join(f'{v:+9.4f}' for v in B[k, i]), file=file)
        out['phases'].append({'name': phase_names[k], 'occupancy': float(occ[k]),
                              'B': B[k].tolist()})
    if p.transitions.state_dependent:
        rows = transition_drivers(p, list(model.feature_spec_.names), top=3)
        print('  largest transition weights (i -> j: feature weight, relative to staying, on '
              'standardized features):', file=file)
        for row in rows[:max(3, K)]:
            print(f'    {phase_names[row["from"]]} -> {phase_names[row["to"]]}: '
                  + ', '.join(f'{f} {v:+.3f}' for f, v in row['features']), file=file)
        out['transition_weights'] = [{'from': phase_names[r['from']], 'to': phase_names[r['to']],
                                      'weights': dict(r['features'])} for r in rows]
    else:
        print('  transition matrix P:', file=file)
        for i in range(K):
            print('    ' + ' '.join(f'{v:.3f}' for v in p.P[i]), file=file)
    return out


def print_accuracy(model, labelled, K, label_names) -> None:
    """One-to-one and many-to-one accuracy on the (labelled) training data."""
    from star_ros.model.scores import segmentation_scores
    res = segmentation_scores([t.labels for t in labelled],
                              viterbi_paths(model, labelled),
                              K, len(label_names) or None)
    o, m = res['one_to_one'], res['many_to_one']
    print(f'  segmentation accuracy vs labels (training data, {len(labelled)} labelled '
          f'trajectories): one-to-one {o["strict"]:.1%} (±1 step {o["tolerant"]:.1%}), '
          f'many-to-one {m["strict"]:.1%}')
