"""What a fitted model says, in numbers a person can read (used by the trainer's report and
the demo's).  Pure functions of the parameters; no inference.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .params import StarParams

__all__ = ['action_effects', 'implausible_phases', 'transition_drivers']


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


def implausible_phases(params: StarParams, occupancy: Sequence[float],
                       min_occupancy: float = 0.02, gain_ratio: float = 10.0,
                       max_spectral_radius: float = 1.1) -> list[dict]:
    """Phases that look like an artefact of the fit rather than a mode of the task.

    A phase is flagged when it holds less than ``min_occupancy`` of the data; when one of
    its action gains |B[k, :, j]| exceeds ``gain_ratio`` times the median over the phases of
    that action's largest gain (a phase that explains a few steps with an extreme gain);
    or when its A (full dynamics) has a spectral radius above ``max_spectral_radius``
    (a phase that diverges on its own).  Returns ``[{'phase', 'reasons': [str, ...]}]``.
    """
    B, A = np.asarray(params.B), np.asarray(params.A)
    occ = np.asarray(occupancy, dtype=float)
    occ = occ / occ.sum() if occ.sum() > 0 else occ
    gains = np.max(np.abs(B), axis=1)                    # (K, m) largest gain per action
    typical = np.median(gains, axis=0)
    out = []
    for k in range(B.shape[0]):
        reasons = []
        if occ[k] < min_occupancy:
            reasons.append(f'occupancy {occ[k]:.1%} < {min_occupancy:.0%}')
        for j in range(B.shape[2]):
            if typical[j] > 0 and gains[k, j] > gain_ratio * typical[j]:
                reasons.append(f'gain {gains[k, j]:.3g} on action {j}, {gains[k, j] / typical[j]:.0f}x '
                               f'the median phase')
        radius = float(np.max(np.abs(np.linalg.eigvals(A[k]))))
        if radius > max_spectral_radius:
            reasons.append(f'A has spectral radius {radius:.3g} > {max_spectral_radius}')
        if reasons:
            out.append({'phase': k, 'reasons': reasons})
    return out
