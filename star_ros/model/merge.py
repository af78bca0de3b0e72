"""Merging two phases of a fitted model into one (then EM continues)."""
from __future__ import annotations

from typing import Optional


from .hmm import Posterior
from .criteria import bic

__all__ = ['merge_phases']


def merge_phases(model, i: int, j: int, trajectories, max_iter: Optional[int] = None):
    """Merge phases i and j of ``model`` into one (index min(i, j)); a new fitted model.

    The merged phase's responsibilities are the sum of i's and j's under the current
    model; one M-step gives the merged parameters, then EM continues (``max_iter``,
    default the model's).  The new model's ``merge_report_`` describes the merge.
    """
    p = model.check_fitted()
    K = p.n_phases
    if not (0 <= i < K and 0 <= j < K and i != j):
        raise ValueError(f'merge_phases: need two distinct phases in 0..{K - 1}, got {i}, {j}')
    keep, drop = min(i, j), max(i, j)
    batch, post = model.posterior(trajectories)
    ll_before = float(post.log_likelihood.sum())
    bic_before = bic(model, trajectories)
    idx = [k for k in range(K) if k != drop]
    merged_post = _merged_posterior(post, keep, drop, idx)
    new = _merged_model(model, keep, drop, idx, max_iter)
    prob = new.em_problem(batch)
    start = prob.m_step(_merged_start(p, prob, idx), merged_post)
    params, mon = prob.run(start, new.tol, new.max_iter)
    _set_merged_fit(new, model, prob, params, mon, [int(keep), int(drop)])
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


def _merged_posterior(post, keep: int, drop: int, idx) -> Posterior:
    """``post`` over the phases ``idx`` with phase ``drop``'s responsibilities (gamma, and xi
    on both ends) added to phase ``keep``'s."""
    gamma = post.gamma.copy()
    gamma[:, keep] += gamma[:, drop]
    gamma = gamma[:, idx]
    xi = post.xi.copy()
    xi[:, keep, :] += xi[:, drop, :]
    xi[:, :, keep] += xi[:, :, drop]
    xi = xi[:, idx][:, :, idx]
    return Posterior(gamma, xi, post.log_likelihood, post.alpha)


def _merged_model(model, keep: int, drop: int, idx, max_iter: Optional[int]):
    """An unfitted model of ``model``'s class with its arguments over the phases ``idx``
    (phase ``keep`` named 'keep+drop')."""
    names = model.phase_names
    kw = model.get_params()
    kw.update(n_phases=len(idx), init_params=None, features=model.feature_spec_,
              state_names=model.state_names, action_names=model.action_names,
              phase_names=[names[k] if k != keep else f'{names[keep]}+{names[drop]}'
                           for k in idx])
    if max_iter is not None:
        kw['max_iter'] = int(max_iter)
    return type(model)(**kw)


def _merged_start(p, prob, idx):
    """Parameters the merge's M-step starts from (over the phases ``idx`` of ``p``)."""
    from .params import StarParams
    # start: the kept phases' dynamics and the components' neutral arrays; the M-step on
    # the merged responsibilities then refits everything
    K, d = len(idx), p.n_features
    comp = {**prob.trans.default_arrays(K, d), **prob.initial.default_arrays(K, d)}
    return StarParams.create(kind=p.kind, A=p.A[idx], B=p.B[idx], c=p.c[idx],
                             Sigma=p.Sigma[idx], feature_matrix=p.feature_matrix,
                             feature_offset=p.feature_offset, feature_ops=p.feature_ops,
                             feature_mean=p.feature_mean,
                             feature_scale=p.feature_scale, **comp)


def _set_merged_fit(new, model, prob, params, mon, merged) -> None:
    """The fitted attributes of the merged model ``new`` (EM result ``params``, ``mon``);
    its training summary is ``model``'s updated with the merge."""
    occ = prob.e_step(params)[0].gamma.sum(0)
    summary = dict(getattr(model, 'training_summary_', {}))
    summary.update(log_likelihood=float(mon.history[-1]), n_iter=mon.n_iter,
                   converged=mon.converged, merged=merged,
                   phase_occupancy=(occ / occ.sum()).tolist())
    new.set_fitted(params, mon, model.feature_spec_, model.n_state_, model.n_action_, summary)
