"""What a fitted model says, in numbers a person can read (used by the trainer's report and
the demo's).  Pure functions of the parameters; no inference.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .params import StarParams

__all__ = ['action_effects', 'transition_drivers', 'phase_occupancy', 'implausible_phases',
           'IMPLAUSIBLE_DEFAULTS']

#: thresholds of :func:`implausible_phases` (each can be overridden by keyword)
IMPLAUSIBLE_DEFAULTS = {'min_occupancy': 0.02, 'min_duration': 2.0, 'max_gain_ratio': 10.0,
                        'max_spectral_radius': 1.1}


def action_effects(params: StarParams, state_names: Sequence[str], action_names: Sequence[str],
                   threshold: float = 0.1) -> list[list[tuple[str, str, float]]]:
    """Per phase, the entries of B that matter: ``[(action, state, B[k, state, action]), ...]``.

    An entry matters when its magnitude exceeds ``threshold`` times the largest magnitude of
    its action column over all phases, so the selection follows each action's own scale.
    """
    B = np.asarray(params.B)
    column_max = np.max(np.abs(B), axis=(0, 1))
    column_max[column_max == 0] = 1.0
    return [[(action_names[j], state_names[i], float(B[k, i, j]))
             for j in range(B.shape[2]) for i in range(B.shape[1])
             if abs(B[k, i, j]) > threshold * column_max[j]]
            for k in range(B.shape[0])]


def transition_drivers(params: StarParams, feature_names: Sequence[str], top: int = 3,
                       skip_bias: bool = True) -> list[dict]:
    """For each transition i -> j (i != j) of a STAR model, the features that drive it.

    The weight of a feature is ``W[i, j] - W[i, i]``: the logit of switching to j relative to
    staying in i, so positive means "more of this feature makes the switch likelier".  Weights
    act on the standardized features, so they compare across features of different units.
    Rows come strongest first.  An ARHMM (no state-dependent transitions) gives ``[]``.
    """
    W = params.transitions.logit_weights(params.component_arrays)
    if W is None:
        return []
    W = np.asarray(W)
    K = W.shape[0]
    keep = [f for f, name in enumerate(feature_names) if not (skip_bias and name == 'bias')]
    rows = []
    for i in range(K):
        for j in range(K):
            if i == j:
                continue
            relative = W[i, j] - W[i, i]
            order = sorted(keep, key=lambda f: -abs(relative[f]))[:top]
            rows.append({'from': i, 'to': j,
                         'features': [(feature_names[f], float(relative[f])) for f in order],
                         'strength': float(max(abs(relative[f]) for f in keep)) if keep else 0.0})
    rows.sort(key=lambda r: -r['strength'])
    return rows


def phase_occupancy(paths: Sequence[np.ndarray], n_phases: int) -> tuple[np.ndarray, np.ndarray]:
    """(occupancy (K,), mean run length in steps (K,)) of decoded phase paths (one per
    episode): the fraction of steps in each phase and the mean length of its runs (0 for a
    phase that never occurs)."""
    counts = np.zeros(n_phases)
    runs = [[] for _ in range(n_phases)]
    for path in paths:
        path = np.asarray(path, dtype=np.int64)
        counts += np.bincount(path, minlength=n_phases)[:n_phases]
        if path.size:
            cuts = np.flatnonzero(np.diff(path)) + 1
            for seg in np.split(path, cuts):
                runs[int(seg[0])].append(seg.size)
    total = max(counts.sum(), 1.0)
    duration = np.array([np.mean(r) if r else 0.0 for r in runs])
    return counts / total, duration


def implausible_phases(params: StarParams, paths: Sequence[np.ndarray],
                       state_names: Sequence[str] | None = None,
                       action_names: Sequence[str] | None = None, **thresholds) -> list[dict]:
    """Phases a person should look at before trusting the model: ``[{phase, reasons}]``.

    ``paths`` are decoded phase paths (e.g. the Viterbi paths of the training episodes).
    A phase is flagged when

    - its occupancy is below ``min_occupancy`` (default 2 % of the steps): a phase spent on
      a few samples (outliers, a controller quirk) rather than a regime of the task;
    - its runs last less than ``min_duration`` steps on average (default 2): it flickers
      instead of describing a stretch of the motion;
    - an action's effect ``|B[k, state, action]|`` exceeds ``max_gain_ratio`` (default 10)
      times the occupancy-weighted mean of that entry over all phases: a gain no other
      phase comes near, fitted to little data (a gain of 47 where the others are ~1);
    - its A (full dynamics) has a spectral radius above ``max_spectral_radius`` (default
      1.1): a phase whose dynamics diverge on their own.

    Returns ``[]`` when nothing is flagged.  The thresholds are in IMPLAUSIBLE_DEFAULTS.
    """
    unknown = set(thresholds) - set(IMPLAUSIBLE_DEFAULTS)
    if unknown:
        raise ValueError(f'implausible_phases: unknown threshold(s) {sorted(unknown)}')
    th = {**IMPLAUSIBLE_DEFAULTS, **thresholds}
    K = params.n_phases
    occ, dur = phase_occupancy(paths, K)
    B = np.abs(np.asarray(params.B))
    ref = np.tensordot(occ, B, axes=(0, 0))                        # (n, m)
    sn = list(state_names) if state_names else [f's{i}' for i in range(B.shape[1])]
    an = list(action_names) if action_names else [f'a{j}' for j in range(B.shape[2])]
    out = []
    for k in range(K):
        reasons = []
        if occ[k] < th['min_occupancy']:
            reasons.append(f'occupancy {100 * occ[k]:.1f} % < {100 * th["min_occupancy"]:.0f} %')
        if occ[k] > 0 and dur[k] < th['min_duration']:
            reasons.append(f'mean duration {dur[k]:.1f} steps < {th["min_duration"]:g}')
        ratio = np.where(ref > 0, B[k] / np.where(ref > 0, ref, 1.0), 0.0)
        i, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        if ratio[i, j] > th['max_gain_ratio']:
            reasons.append(f'gain {sn[i]}/{an[j]} = {params.B[k, i, j]:.3g}, '
                           f'{ratio[i, j]:.0f}x the phases\' mean {ref[i, j]:.3g}')
        radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(params.A[k])))))
        if radius > th['max_spectral_radius']:
            reasons.append(f'A has spectral radius {radius:.3g} > {th["max_spectral_radius"]:g}')
        if reasons:
            out.append({'phase': k, 'occupancy': float(occ[k]), 'mean_duration': float(dur[k]),
                        'reasons': reasons})
    return out
