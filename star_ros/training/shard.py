"""One shard of a sharded EM fit: the trajectories that live on one worker (pure numpy).

A shard loads its own data where it runs (bags through the assembler, or synthetic data for
benchmarks), and answers the driver (``star_ros.training.sharded``) with small arrays only:
column sums for the global scalings, E-step sufficient statistics (log-likelihood, dynamics
moments, counts, time-order sums) and, for the softmax M-steps, the data terms (value and
gradient, or Hessian) of one regression at given weights.  The posterior of the last E-step
stays in the shard.
"""
from __future__ import annotations

import numpy as np

from star_ros.model import StarModel
from star_ros.model.components import SoftmaxRegressionTerms
from star_ros.model.data import as_trajectories, pack
from star_ros.model.em import EMProblem

__all__ = ['EMShard', 'load_bags', 'load_synthetic']


def load_bags(paths, task_spec, min_transitions: int = 2):
    """(trajectories, per-bag summaries, per trajectory its step stamps and source) of
    rosbag2 bags, read on the worker that runs this (a bag is opened once; a bad bag raises
    BagError naming it)."""
    from pathlib import Path
    from star_ros.assembler import load_bag
    from star_ros.taskspec import load_task_spec
    spec = load_task_spec(task_spec)
    out, summaries, meta = [], [], []
    for p in paths:
        res = load_bag(p, spec, min_transitions=min_transitions)
        out.extend((e.states, e.actions) for e in res.episodes)
        meta.extend((e.stamps, e.source) for e in res.episodes)
        summaries.append({'bag': str(Path(p).resolve()), 'episodes': len(res.episodes),
                          'transitions': int(sum(e.T for e in res.episodes)),
                          'dropped_steps': res.stats['dropped_steps'],
                          'skipped_messages': res.stats['skipped_messages']})
    return out, summaries, meta


def load_synthetic(seed: int, n_seq: int, T: int, noise: float = 1e-2):
    """Synthetic STAR trajectories (benchmarks): n=6, m=2, K=3, full dynamics."""
    from star_ros.model import synthetic
    p = synthetic.make_params(n=6, m=2, K=3, dynamics='full', noise=noise, rng=0)
    trajs, _ = synthetic.sample_dataset(p, n_seq, T, rng=seed)
    meta = [(np.arange(len(s)), f'synthetic {seed}#{i}') for i, (s, _) in enumerate(trajs)]
    return trajs, [{'synthetic': [int(seed), int(n_seq), int(T)]}], meta


class EMShard:
    """The worker side of a sharded fit.  ``loader`` (a function name of this module) and
    ``loader_args`` make the trajectories; ``options`` are the StarModel's get_params()."""

    def __init__(self, loader, loader_args, options: dict):
        make = {'bags': load_bags, 'synthetic': load_synthetic}[loader]
        trajs, self.summaries, self.meta = make(*loader_args)
        if not trajs:
            raise ValueError(f'shard {loader_args!r}: no trajectories')
        self._use(as_trajectories(trajs))
        self.model = StarModel(**options)
        self.spec = self.model.feature_spec_for(self.batch.states.shape[1])
        dyn, init, trans = self.model.components(self.batch.states.shape[1])
        self.dyn, self.init, self.trans = dyn, init, trans
        self.prob = None
        self.post = None
        self._terms = {}

    def _use(self, trajs):
        self.trajs = trajs
        self.batch = pack(trajs) if trajs else None
        self._values = None

    # ---------------------------------------------------------------- the value screen
    def _screen(self):
        from .sharded_screen import ShardValues
        if self._values is None:
            self._values = ShardValues((s, a, *m) for (s, a), m in zip(self.trajs, self.meta))
        return self._values

    def screen_extent(self, what):
        return self._screen().extent(what)

    def screen_count(self, what, thresholds, centre=None):
        return self._screen().count_at_most(what, thresholds, centre)

    def screen_hits(self, what, centre, spread, threshold, n_examples):
        return self._screen().hits(what, centre, spread, threshold, n_examples)

    def drop_episodes(self, indices) -> int:
        """Leave out the trajectories at ``indices`` (before the fit); how many are left."""
        gone = set(indices)
        keep = [i for i in range(len(self.trajs)) if i not in gone]
        self.meta = [self.meta[i] for i in keep]
        self._use([self.trajs[i] for i in keep])
        return len(keep)

    # ---------------------------------------------------------------- sizes and scalings
    def sizes(self):
        b = self.batch
        return {'n_seq': b.n_seq, 'n_transitions': b.n_samples, 'n_state': b.states.shape[1],
                'n_action': b.actions.shape[1], 'sources': self.summaries}

    def feature_sums(self, mean=None):
        phi = self.spec.transform(self.batch.states)
        if mean is None:
            return phi.shape[0], phi.sum(0)
        c = phi - mean
        return (c * c).sum(0)

    def dynamics_sums(self, x_mean=None):
        X, Y = self.dyn.regression_arrays(self.batch, self.model.n_phases)
        return self.dyn.column_sums(X, Y, x_mean)

    def lengths(self) -> list[int]:
        """T of each trajectory, in the shard's order (the order its loader read them)."""
        return [int(a.shape[0]) for _, a in self.trajs]

    def pieces(self, ranges):
        """``(states[c:e+1], actions[c:e])`` of each ``(trajectory, c, e)`` of ``ranges``
        (the initialization's data, chosen by the driver)."""
        return [(self.trajs[i][0][c:e + 1], self.trajs[i][1][c:e]) for i, c, e in ranges]

    def setup(self, dynamics_scaling):
        self.prob = EMProblem(self.batch, self.model.n_phases, self.dyn, self.init, self.trans,
                              self.spec.matrix, self.spec.offset, self.spec.bias_mask,
                              self.model.min_phase_weight, dynamics_scaling=dynamics_scaling,
                              feature_ops=self.spec.ops)
        return True

    # ---------------------------------------------------------------- E-step
    def e_step(self, params):
        """Sufficient statistics of the E-step at ``params`` (the posterior is kept)."""
        prob, b = self.prob, self.batch
        post, _ = prob.e_step(params)
        self.post, self.params = post, params
        self._terms = {}
        S = b.n_seq
        M, wsum = self.dyn.moments(prob.dd, post.gamma)
        t = b.time_index().astype(float)
        T = b.lengths[b.order][b.rank_index()].astype(float)
        u = (t + 0.5) / T
        out = {'log_likelihood': float(post.log_likelihood.sum()), 'moments': M, 'wsum': wsum,
               'occupancy': post.gamma.sum(0), 'time_sum': (post.gamma * u[:, None]).sum(0)}
        if hasattr(self.init, 'count_statistic'):
            out['initial_counts'] = self.init.count_statistic(post.gamma[:S])
        if hasattr(self.trans, 'count_statistic') and b.n_samples > S:
            out['transition_counts'] = self.trans.count_statistic(post.xi)
        return out

    # ---------------------------------------------------------------- softmax M-steps
    def _regression(self, which: str, k: int) -> SoftmaxRegressionTerms:
        key = (which, k)
        if key not in self._terms:
            S = self.batch.n_seq
            params = self.params
            phi = self.prob.std_phi(params)
            if which == 'initial':
                targets = self.init.regression_targets(self.post.gamma[:S])
                rows, phi2 = phi[:S], None
            else:
                targets = self.trans.regression_targets(self.post.xi)
                rows, phi2 = phi[S:], self.prob.std_phi2(params)
            self._terms[key] = SoftmaxRegressionTerms(rows, targets[k][2], Phi2=phi2)
        return self._terms[key]

    def regression_weight(self, which: str, k: int):
        return self._regression(which, k).weight

    def regression_value(self, which: str, k: int, w):
        return self._regression(which, k).value(w)

    def regression_hessian(self, which: str, k: int, w):
        return self._regression(which, k).hessian(w)

