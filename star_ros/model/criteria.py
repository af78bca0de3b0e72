"""Information criteria of a fitted model (BIC), for model selection and phase merging."""
from __future__ import annotations

import math

from .data import as_trajectories

__all__ = ['bic']


def bic(model, trajectories) -> float:
    """Bayesian information criterion  -2 log L + k log N  (N = number of transitions)."""
    trajs = as_trajectories(trajectories)
    N = sum(a.shape[0] for _, a in trajs)
    return float(-2.0 * model.score(trajs) + model.n_free_parameters() * math.log(N))
