"""Cross-validated scores of each candidate number of phases, per fold and per held-out
episode: the held-out log-likelihood per transition, the held-out multi-step forecast error
(the library's mixture forecast, :func:`star_ros.model.forecast.forecast_every_step`, the one
``evaluate`` and the MPC use), BIC of a fit on all episodes and that fit's implausible
phases.  :mod:`.k_rules` turns the table into a choice of K.

The folds are those of :func:`star_ros.model.selection.cross_validate_n_phases` (the same
seed gives the same folds and the same fold log-likelihoods), so the log-likelihood rule
chooses here exactly as it does there.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ['cross_validate_scores', 'forecast_scale', 'forecast_error_sums', 'predicted_dims']


def predicted_dims(model) -> list[int]:
    """The state dimensions a forecast predicts: all but a transition-only (``observed``)
    group, whose forecast is its last value whatever K is (``evaluate``'s default too)."""
    n = model.params_.n_state
    groups = model.dynamics_groups_for(n) or []
    observed = {int(i) for g in groups if g.across == 'observed' for i in g.rows}
    return [i for i in range(n) if i not in observed]


def forecast_scale(trajs, dims: Sequence[int]) -> np.ndarray:
    """(len(dims),) the variance of each dimension over every state of every episode: the
    unit a dimension's forecast error is measured in (the standardization the features get),
    so that dimensions in metres, radians or newtons weigh by how much of their spread the
    forecast misses and no robot needs a scale of its own.  (Not the error of holding the
    last state: that would give a dimension nobody can predict, a random walk, the weight of
    the one that matters, and its estimation noise would decide K.)"""
    S = np.concatenate([np.asarray(s, dtype=float)[:, dims] for s, _ in trajs])
    scale = S.var(0)
    # a dimension that never moves has no scale: weigh it as the mean of the others
    pos = scale > 0
    return np.where(pos, scale, scale[pos].mean() if pos.any() else 1.0)


def forecast_error_sums(model, states, actions, horizon: int, dims, scale) -> tuple[float, int]:
    """(sum, count) of the scaled squared errors of the mixture forecast over horizons 1..H,
    the ``dims`` and every start with a full horizon of one episode (0, 0 if it is shorter)."""
    from star_ros.model.forecast import forecast_every_step
    states = np.asarray(states, dtype=float)
    starts, means = forecast_every_step(model, states, actions, horizon)
    if starts.size == 0:
        return 0.0, 0
    truth = np.stack([states[t + 1:t + 1 + horizon] for t in starts])[:, :, dims]
    err = (means[:, :, dims] - truth) ** 2 / scale
    return float(err.sum()), int(err.size)


def _fold_assignment(S: int, n_folds: int, random_state) -> tuple[int, np.ndarray]:
    # cross_validate_n_phases' assignment, so both give the same folds for a seed
    n_folds = int(min(max(2, n_folds), S))
    return n_folds, np.random.default_rng(random_state).permutation(np.arange(S) % n_folds)


def _score_fold(model, test, horizon, dims, scale):
    ll = model.log_likelihoods(test)
    fc = [forecast_error_sums(model, s, a, horizon, dims, scale) for s, a in test]
    return ll, fc


def cross_validate_scores(trajectories, candidates: Sequence[int], n_folds: int = 5,
                          horizon: int = 10, model_kw: dict | None = None) -> dict:
    """Per candidate K: CV over whole episodes and a fit on all of them.

    ``trajectories``: (states, actions) pairs; ``model_kw``: the StarModel arguments other
    than ``n_phases`` (``random_state`` seeds the fits and the folds, as in
    ``cross_validate_n_phases``).  Returns a dict of K -> list tables: ``fold_loglik`` and
    ``episode_loglik`` (held-out log-likelihood per transition of each fold / episode),
    ``fold_forecast`` and ``episode_forecast`` (held-out mean squared forecast error of the
    predicted dimensions over horizons 1..``horizon``, each dimension in units of its
    variance, :func:`forecast_scale`; NaN for an episode shorter than the horizon), ``bic`` and
    ``implausible`` (the phases :func:`~star_ros.model.describe.implausible_phases` flags in
    the fit on all episodes), plus ``fold_of``, ``n_folds``, ``horizon``, ``dims``, ``scale``.
    """
    from star_ros.model import StarModel
    from star_ros.model.criteria import bic
    from star_ros.model.data import as_trajectories
    from star_ros.model.describe import implausible_phases
    trajs = as_trajectories(trajectories)
    kw = dict(model_kw or {})
    kw.pop('n_phases', None)
    seed = kw.pop('random_state', 0)
    S = len(trajs)
    n_folds, fold_of = _fold_assignment(S, n_folds, seed)
    T = np.array([a.shape[0] for _, a in trajs], dtype=float)
    out = {k: {} for k in ('fold_loglik', 'episode_loglik', 'fold_forecast', 'episode_forecast',
                           'bic', 'implausible')}
    dims = scale = None
    for K in candidates:
        ep_ll, ep_fc = np.full(S, np.nan), np.full((S, 2), 0.0)
        for f in range(n_folds):
            idx = np.flatnonzero(fold_of == f)
            m = StarModel(n_phases=K, random_state=seed, **kw).fit([trajs[i] for i in
                                                                   np.flatnonzero(fold_of != f)])
            if dims is None:
                dims = predicted_dims(m)
                scale = forecast_scale(trajs, dims)
            ll, fc = _score_fold(m, [trajs[i] for i in idx], horizon, dims, scale)
            ep_ll[idx], ep_fc[idx] = ll, fc
        out['episode_loglik'][K] = (ep_ll / T).tolist()
        out['fold_loglik'][K] = [float(ep_ll[fold_of == f].sum() / T[fold_of == f].sum())
                                 for f in range(n_folds)]
        with np.errstate(invalid='ignore', divide='ignore'):
            out['episode_forecast'][K] = (ep_fc[:, 0] / ep_fc[:, 1]).tolist()
        out['fold_forecast'][K] = [float(ep_fc[fold_of == f, 0].sum()
                                         / max(ep_fc[fold_of == f, 1].sum(), 1))
                                   for f in range(n_folds)]
        full = StarModel(n_phases=K, random_state=seed, **kw).fit(trajs)
        out['bic'][K] = bic(full, trajs)
        paths = [np.asarray(p) for p in full.predict(trajs)]
        out['implausible'][K] = implausible_phases(full.params_, paths, full.state_names,
                                                   full.action_names)
    out.update(candidates=[int(k) for k in candidates], fold_of=fold_of.tolist(),
               n_folds=n_folds, horizon=int(horizon), dims=list(dims or []),
               scale=(scale.tolist() if scale is not None else []))
    return out
