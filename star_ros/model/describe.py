"""What a fitted model says, in numbers a person can read (used by the trainer's report and
the demo's).  Pure functions of the parameters; no inference.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .params import StarParams

__all__ = ['action_effects', 'transition_drivers']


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
