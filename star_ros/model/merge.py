"""Merging two phases of a fitted model into one (then EM continues)."""
from __future__ import annotations

from typing import Optional


from .hmm import Posterior
from .selection import bic

__all__ = ['merge_phases']


def merge_phases(model, i: int, j: int, trajectories, max_iter: Optional[int] = None):
    """Merge phases i and j of ``model`` into one (index min(i, j)); a new fitted model.

    The merged phase's responsibilities are the sum of i's and j's under the current
    model; one M-step gives the merged parameters, then EM continues (``max_iter``,
    default the model's).  The new model's ``merge_report_`` describes the merge.
    """
    from .model import StarModel
    from .params import StarParams
    p = model.check_fitted()
    K = p.n_phases
    if not (0 <= i < K and 0 <= j < K and i != j):
        raise ValueError(f'merge_phases: need two distinct phases in 0..{K - 1}, got {i}, {j}')
    keep, drop = min(i, j), max(i, j)
    batch, post = model.posterior(trajectories)
    ll_before = float(post.log_likelihood.sum())
    bic_before = bic(model, trajectories)
    idx = [k for k in range(K) if k != drop]
    gamma = post.gamma.copy()
    gamma[:, keep] += gamma[:, drop]
    gamma = gamma[:, idx]
    xi = post.xi.copy()
    xi[:, keep, :] += xi[:, drop, :]
    xi[:, :, keep] += xi[:, :, drop]
    xi = xi[:, idx][:, :, idx]
    names = model.phase_names
    kw = model.get_params()
    kw.update(n_phases=K - 1, init_params=None, features=model.feature_spec_,
              state_names=model.state_names, action_names=model.action_names,
              phase_names=[names[k] if k != keep else f'{names[keep]}+{names[drop]}'
                           for k in idx])
    if max_iter is not None:
        kw['max_iter'] = int(max_iter)
    new = StarModel(**kw)
    prob = new.em_problem(batch)
    # start: the kept phases' dynamics and the components' neutral arrays; the M-step on
    # the merged responsibilities then refits everything
    d = p.n_features
    comp = {**prob.trans.default_arrays(K - 1, d), **prob.initial.default_arrays(K - 1, d)}
    start = StarParams.create(kind=p.kind, A=p.A[idx], B=p.B[idx], c=p.c[idx],
                              Sigma=p.Sigma[idx], feature_matrix=p.feature_matrix,
                              feature_offset=p.feature_offset, feature_mean=p.feature_mean,
                              feature_scale=p.feature_scale, **comp)
    start = prob.m_step(start, Posterior(gamma, xi, post.log_likelihood, post.alpha))
    params, mon = prob.run(start, new.tol, new.max_iter)
    new.params_ = params
    new.monitor_ = mon
    new.feature_spec_ = model.feature_spec_
    new.feature_scaling_ = (params.feature_mean.copy(), params.feature_scale.copy())
    new.n_state_, new.n_action_, new.n_features_ = model.n_state_, model.n_action_, model.n_features_
    new.offset_ = new.resolved_offset()
    new.set_fitted_names(model.n_state_, model.n_action_)
    new.training_summary_ = dict(getattr(model, 'training_summary_', {}))
    occ = prob.e_step(params)[0].gamma.sum(0)
    new.training_summary_.update(log_likelihood=float(mon.history[-1]), n_iter=mon.n_iter,
                                 converged=mon.converged, merged=[int(keep), int(drop)],
                                 phase_occupancy=(occ / occ.sum()).tolist())
    bic_after = bic(new, trajectories)
    new.merge_report_ = {
        'merged': [int(keep), int(drop)], 'new_phase': int(keep),
        'phase_map': {int(k): (int(idx.index(k)) if k in idx else int(keep)) for k in range(K)},
        'log_likelihood_before': ll_before, 'log_likelihood_after': float(mon.history[-1]),
        'bic_before': float(bic_before), 'bic_after': float(bic_after),
        'n_iter': int(mon.n_iter), 'phase_names': list(new.phase_names),
    }
    new.training_summary_['merge_report'] = new.merge_report_
    return new
