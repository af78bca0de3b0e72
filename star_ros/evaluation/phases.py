"""Names and descriptions of learned phases, in numbers a person can check.

* With labels: each learned phase takes the name of the label most of its steps carry
  (majority vote; a second phase with the same majority gets ``<name>_2``), printed with the
  confusion counts.
* Without labels: neutral names ``phase_0..`` and a description of each phase: what moves
  (the state dimensions that change most per step in it, with their mean speed), its
  occupancy and its typical duration.  The spec's ``phase_names`` are attached only by a rule
  the user asks for (``by-order``: in the order the phases occur in time, with a warning).
"""
from __future__ import annotations

import sys
from typing import Sequence

import numpy as np

__all__ = ['NAMING_RULES', 'describe_phases', 'names_by_majority', 'print_confusion',
           'print_descriptions', 'viterbi_paths', 'warn_implausible']

NAMING_RULES = ('labels', 'neutral', 'by-order')


def viterbi_paths(model, episodes) -> list[np.ndarray]:
    """The Viterbi phase path of every episode (objects with ``states`` and ``actions``), in
    one batched call: a call per episode costs the model terms' set-up each time, which was
    most of a 1,000-bag trainer run (bench/bench_trainer.py)."""
    episodes = list(episodes)
    if not episodes:
        return []
    return [np.asarray(p) for p in model.predict([(e.states, e.actions) for e in episodes])]


def names_by_majority(C: np.ndarray, label_names: Sequence[str]) -> list[str]:
    """Per learned phase (rows of the confusion ``C`` (K, L)), the majority label's name;
    repeats numbered ``_2, _3``; a phase without labelled steps keeps ``phase_k``."""
    C = np.asarray(C)
    names, used = [], {}
    for k in range(C.shape[0]):
        if C[k].sum() == 0:
            names.append(f'phase_{k}')
            continue
        j = int(np.argmax(C[k]))
        base = label_names[j] if j < len(label_names) else f'label_{j}'
        used[base] = used.get(base, 0) + 1
        names.append(base if used[base] == 1 else f'{base}_{used[base]}')
    return names


def _runs(path: np.ndarray) -> list[tuple[int, int, int]]:
    """(phase, start, end) of each run of a phase path (transitions start..end-1)."""
    if path.size == 0:
        return []
    cut = np.flatnonzero(np.diff(path)) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, path.size]
    return [(int(path[s]), int(s), int(e)) for s, e in zip(starts, ends)]


def describe_phases(model, episodes, state_names: Sequence[str], top: int = 2) -> list[dict]:
    """Per phase: ``occupancy`` (share of smoothed posterior mass), ``steps`` (Viterbi),
    ``duration_steps`` / ``duration_s`` (median run length), ``moves``: the ``top`` state
    dimensions that move most in the phase -- net displacement over each run of the phase
    (so jitter, which does not add up, counts little), per step, as a share of that
    dimension's range over all the data (``relative``) -- each with its mean speed
    (net displacement per second).

    ``episodes``: objects with ``states``, ``actions`` and ``stamps`` (ns) as the
    assembler's; without stamps a step counts as 1 s."""
    K = model.n_phases
    gamma = np.concatenate([np.asarray(g) for g in model.predict_proba(
        [(ep.states, ep.actions) for ep in episodes])])
    occ = gamma.sum(0) / max(gamma.shape[0], 1)
    all_states = np.concatenate([np.asarray(ep.states) for ep in episodes])
    scale = np.ptp(all_states, axis=0) + 1e-300
    net = np.zeros((K, all_states.shape[1]))
    steps, seconds, lengths = np.zeros(K), np.zeros(K), [[] for _ in range(K)]
    for ep, path in zip(episodes, viterbi_paths(model, episodes)):
        states = np.asarray(ep.states)
        stamps = getattr(ep, 'stamps', None)
        t_s = (np.asarray(stamps) - stamps[0]) / 1e9 if stamps is not None \
            else np.arange(len(states), dtype=float)
        for k, a, b in _runs(path):
            net[k] += np.abs(states[b] - states[a])
            steps[k] += b - a
            seconds[k] += t_s[b] - t_s[a]
            lengths[k].append(b - a)
    out = []
    for k in range(K):
        dt = seconds[k] / steps[k] if steps[k] else 0.0
        row = {'phase': k, 'occupancy': float(occ[k]), 'steps': int(steps[k]),
               'duration_steps': float(np.median(lengths[k])) if lengths[k] else 0.0,
               'duration_s': float(np.median(lengths[k]) * dt) if lengths[k] else 0.0,
               'moves': []}
        if steps[k]:
            rel = net[k] / steps[k] / scale
            for i in np.argsort(-rel)[:top]:
                row['moves'].append({'state': state_names[i], 'relative': float(rel[i]),
                                     'speed': float(net[k, i] / seconds[k]) if seconds[k] else 0.0})
        out.append(row)
    return out


def print_descriptions(rows: list[dict], names: Sequence[str], file=None) -> None:
    file = file or sys.stdout
    print('  what each phase is (Viterbi paths of the data):', file=file)
    for r in rows:
        moves = ', '.join(f'{m["state"]} {m["relative"]:.1%} of its range per step '
                          f'({m["speed"]:.3g}/s)'
                          for m in r['moves']) or 'no step in this phase'
        print(f'    {names[r["phase"]]}: occupancy {r["occupancy"]:.1%}, typical duration '
              f'{r["duration_steps"]:.0f} steps ({r["duration_s"]:.3g} s); moves: {moves}',
              file=file)


def print_confusion(C, phase_names: Sequence[str], label_names: Sequence[str], file=None) -> None:
    """The confusion counts, one row per learned phase."""
    file = file or sys.stdout
    C = np.asarray(C)
    cols = [label_names[j] if j < len(label_names) else f'label_{j}' for j in range(C.shape[1])]
    width = max([len(c) for c in cols] + [6])
    print('  confusion (rows: learned phases, columns: labels):', file=file)
    print('    ' + ' ' * 18 + ' '.join(f'{c:>{width}}' for c in cols), file=file)
    for k in range(C.shape[0]):
        print(f'    {phase_names[k]:>18}' + ' '.join(f'{v:>{width + 1}d}' if j == 0 else
                                                     f'{v:>{width}d}' for j, v in enumerate(C[k])),
              file=file)


def warn_implausible(model, episodes, phase_names: Sequence[str], prog: str,
                     file=None) -> list[dict]:
    """Print a warning for each implausible phase (``star_ros.model.describe``) of the
    episodes' Viterbi paths."""
    from star_ros.model.describe import implausible_phases
    file = file or sys.stderr
    paths = viterbi_paths(model, episodes)
    flagged = implausible_phases(model.params_, paths, model.state_names, model.action_names)
    for f in flagged:
        print(f'{prog}: warning: phase {phase_names[f["phase"]]!r} looks implausible: '
              f'{"; ".join(f["reasons"])} (fewer phases, more data or more restarts may help)',
              file=file)
    return flagged
