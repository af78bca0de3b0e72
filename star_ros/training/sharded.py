"""Sharded EM: the driver of a fit whose data live in shards (one per worker).

The driver holds the parameters and does every M-step solve; the shards
(:class:`star_ros.training.shard.EMShard`, local objects or Dask actors) return sums: the
global feature and dynamics scalings (two passes of column sums), E-step sufficient
statistics, and per Newton step of each softmax regression its value and gradient (or
Hessian) on the shard's rows.  Only these small arrays move.  The iteration is the
single-process one: the same scalings, the same moment solve, the same ``newton_minimize``
(over summed terms), the same loop (``run_em``: the monitor decides), so a sharded fit equals the single-process
fit from the same start up to the order of floating-point sums.  Phases that lose their
samples are not re-seeded here (that needs a global ranking of samples); the monitor records
such a phase instead.
"""
from __future__ import annotations

import time

import numpy as np

from star_ros.model import StarModel
from star_ros.model.components import newton_minimize
from star_ros.model.data import pack
from star_ros.model.em import ConvergenceMonitor, feature_scaling_from_sums, run_em

__all__ = ['fit_sharded', 'call_all', 'shard_order']


def call_all(shards, method: str, *args):
    """Call ``method`` on every shard (Dask actors run in parallel), results in shard order."""
    pending = [getattr(s, method)(*args) for s in shards]
    return [p.result() if hasattr(p, 'result') else p for p in pending]


def _sum(items):
    total = items[0]
    for x in items[1:]:
        total = total + x
    return total


def _scalings(model: StarModel, shards, n_state: int):
    """(feature mean, feature scale, dynamics scaling) of all shards' data."""
    first = call_all(shards, 'feature_sums')
    n = sum(c for c, _ in first)
    total = _sum([s for _, s in first])
    centred = _sum(call_all(shards, 'feature_sums', total / n))
    spec = model.feature_spec_for(n_state)
    mean, scale = feature_scaling_from_sums(n, total, centred, spec.bias_mask)
    dyn = model.components(n_state)[0]
    d1 = call_all(shards, 'dynamics_sums')
    first_sums = {k: _sum([d[k] for d in d1]) for k in d1[0]}
    x_mean = dyn.scaling(first_sums)[0]
    d2 = call_all(shards, 'dynamics_sums', x_mean)
    second = {k: _sum([d[k] for d in d2]) for k in d2[0]}
    return mean, scale, dyn.scaling(first_sums, second)


class _Driver:
    def __init__(self, model: StarModel, shards, dynamics_scaling, sizes):
        self.model, self.shards = model, shards
        n, m = sizes['n_state'], sizes['n_action']
        self.dyn, self.init, self.trans = model.components(n)
        if self.trans.sticky:
            raise ValueError('sticky > 0 is not supported by sharded training (fit in one process)')
        self.K = model.n_phases
        self.n, self.m = n, m
        p = (n if self.dyn.layout == 'full' else 0) + m + (1 if model.resolved_offset() else 0)
        self.dd = self.dyn.build(np.zeros((0, p)), np.zeros((0, n)), dynamics_scaling)

    def log_prior(self, params) -> float:
        comp = params.component_arrays
        return (self.dyn.log_prior(params, self.dd) + self.init.log_prior(comp)
                + self.trans.log_prior(comp))

    def regression(self, component, which: str, arrays: dict, n_rows_ok: bool) -> dict:
        """The softmax M-step of ``component`` by Newton over the shards' summed terms."""
        K = self.K
        probe = np.zeros((0, K)) if which == 'initial' else np.zeros((0, K, K))
        out = {}
        for k, (name, idx, _) in enumerate(component.regression_targets(probe)):
            current = arrays[name] if idx is None else arrays[name][idx]
            weight = sum(call_all(self.shards, 'regression_weight', which, k))
            if weight == 0 or not n_rows_ok:
                new = np.zeros_like(current) if component.l2 > 0 else current
            else:
                def value(w, k=k):
                    parts = call_all(self.shards, 'regression_value', which, k, w)
                    return sum(f for f, _ in parts), _sum([g for _, g in parts])

                def hessian(w, k=k):
                    return _sum(call_all(self.shards, 'regression_hessian', which, k, w))
                new = newton_minimize(value, hessian, current, component.l2, weight,
                                      getattr(component, 'maxiter', 50)).reshape(current.shape)
            if idx is None:
                out[name] = new
            else:
                out.setdefault(name, np.array(arrays[name], dtype=float))[idx] = new
        return out

    def m_step(self, params, stats):
        upd = self.dyn.m_step_from_moments(_sum([s['moments'] for s in stats]),
                                           _sum([s['wsum'] for s in stats]), self.n, self.m,
                                           self.dd)
        comp = params.component_arrays
        for component, which, counts in ((self.init, 'initial', 'initial_counts'),
                                         (self.trans, 'transitions', 'transition_counts')):
            if hasattr(component, 'count_statistic'):
                if all(counts in s for s in stats):
                    upd.update(component.m_step_from_counts(
                        comp, _sum([s[counts] for s in stats])))
            else:
                upd.update(self.regression(component, which, comp, True))
        return params.replace(**upd)

    def e_step(self, params):
        stats = call_all(self.shards, 'e_step', params)
        return float(sum(s['log_likelihood'] for s in stats)), stats

    def unseeded(self, stats, iteration: int):
        """Phases that lost their samples, recorded (``n_seed`` 0): re-seeding needs a global
        ranking of the samples, which the shards do not have."""
        occ = _sum([s['occupancy'] for s in stats])
        return stats, [{'iteration': iteration, 'phase': int(k), 'weight': float(occ[k]),
                        'n_seed': 0, 'note': 'not re-seeded (sharded fit)'}
                       for k in np.flatnonzero(occ < self.model.min_phase_weight)]

    def run(self, params, tol, max_iter, n_samples: int, callback=None):
        """The EM loop of every fit (``run_em``) over the shards; returns (params, monitor,
        the shards' E-step statistics of params)."""
        mon = ConvergenceMonitor(tol, max_iter)
        mon.n_samples = n_samples
        params, stats = run_em(params, self.e_step, self.m_step, self.log_prior, mon, callback,
                               self.unseeded)
        if stats is None:
            stats = call_all(self.shards, 'e_step', params)
        return params, mon, stats


def _gather_pieces(shards, order, pieces):
    """The initialization's pieces, fetched from the shards that hold them, in ``pieces``'
    order (``pieces`` index ``order``, the global trajectory order)."""
    wanted = {}
    for j, (g, c, e) in enumerate(pieces):
        shard, local = order[g]
        wanted.setdefault(shard, []).append((j, (local, c, e)))
    got = {}
    for shard, items in wanted.items():
        arrays = call_all([shards[shard]], 'pieces', [r for _, r in items])[0]
        got.update(zip((j for j, _ in items), arrays))
    return [got[j] for j in range(len(pieces))]


def _initialize(model: StarModel, shards, order, rng, mean, scale):
    """The start a single-process fit on the same trajectories in the global ``order``
    (``[(shard, index in the shard)]``) draws from the same ``rng``: the same pieces
    (chosen from the lengths alone), packed in the same order, the same init."""
    lengths_by_shard = call_all(shards, 'lengths')
    lengths = [lengths_by_shard[s][i] for s, i in order]
    pieces = model.init_pieces(lengths, rng)
    if pieces is None:
        pieces = [(g, 0, T) for g, T in enumerate(lengths)]
    sub = model.em_problem(pack(_gather_pieces(shards, order, pieces)))
    return model.initialize_on(sub, rng, mean, scale)


def shard_order(shards) -> list[tuple[int, int]]:
    """The default global trajectory order: shard after shard, each in its own order."""
    return [(s, i) for s, n in enumerate(call_all(shards, 'lengths')) for i in range(len(n))]


def fit_sharded(model: StarModel, shards, init_params=None, callback=None,
                order=None) -> StarModel:
    """Fit ``model`` (its constructor options) by EM on the data of ``shards``; returns the
    model with the fitted attributes a single-process ``fit`` sets.  ``init_params``
    (default: the model's) starts EM; otherwise the initialization runs on the driver, on the
    pieces a single-process fit on the trajectories in ``order`` (``[(shard, index in the
    shard)]``, default :func:`shard_order`) would choose with the model's ``random_state``,
    so the same data and seed give the same start (up to the order of the scalings' sums).
    ``n_restarts`` initializations run one after the other from one rng; the best wins."""
    t0 = time.perf_counter()
    sizes_all = call_all(shards, 'sizes')
    sizes = sizes_all[0]
    n_trans = sum(s['n_transitions'] for s in sizes_all)
    n_trajs = sum(s['n_seq'] for s in sizes_all)
    mean, scale, dyn_scaling = _scalings(model, shards, sizes['n_state'])
    call_all(shards, 'setup', dyn_scaling)
    spec = model.feature_spec_for(sizes['n_state'])
    init_params = model.init_params if init_params is None else init_params
    order = shard_order(shards) if order is None else list(order)
    rng = np.random.default_rng(model.random_state)
    driver = _Driver(model, shards, dyn_scaling, sizes)
    best, restarts = None, []
    for r in range(max(1, model.n_restarts)):
        if init_params is not None and r == 0:
            p0 = model.check_init_params(init_params, sizes['n_state'], sizes['n_action'], spec)
        else:
            p0 = _initialize(model, shards, order, rng, mean, scale)
        params, mon, stats = driver.run(p0, model.tol, model.max_iter, n_trans, callback)
        mon.initial_params = p0
        restarts.append(float(mon.objective_history[-1]))
        if best is None or mon.objective_history[-1] > best[1].objective_history[-1]:
            best = (params, mon, stats, p0)
    params, mon, stats, p0 = best
    occ = _sum([s['occupancy'] for s in stats])
    if model.phase_order == 'time' and model.n_phases > 1:
        mean_u = _sum([s['time_sum'] for s in stats]) / np.maximum(occ, 1e-300)
        perm = np.argsort(mean_u, kind='stable')
        params, p0, occ = params.permuted(perm), p0.permuted(perm), occ[perm]
    model.initial_params_ = p0
    return model.set_fitted(params, mon, spec, sizes['n_state'], sizes['n_action'], {
        'n_trajectories': n_trajs, 'n_transitions': n_trans,
        'log_likelihood': float(mon.history[-1]), 'objective': float(mon.objective_history[-1]),
        'n_iter': int(mon.n_iter), 'converged': bool(mon.converged),
        'restart_objectives': restarts,
        'phase_occupancy': (occ / occ.sum()).tolist(), 'reseeded': list(mon.reseeded),
        'init': 'init_params' if init_params is not None else model.init,
        'fit_seconds': time.perf_counter() - t0, 'shards': len(shards),
    })
