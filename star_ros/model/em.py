"""EM for STAR / ARHMM: convergence monitor, initialization, E- and M-steps on packed data."""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, List, Optional

import numpy as np
from scipy.cluster.vq import ClusterError

from . import featuremap, parallel
from .blocked import blocked_e_step
from .components import (DynamicsData, GaussianDynamics, emission_log_likelihoods,
                         emission_regressors)
from .components.base import sticky_point
from .components.softmax_regression import feature_products
from .data import PackedBatch
from .hmm import Posterior, posterior, viterbi
from .params import StarParams

__all__ = ['ConvergenceMonitor', 'EMProblem', 'kmeans', 'feature_scaling',
           'feature_scaling_from_sums', 'arhmm_params_from_star', 'run_em']

# verdicts of ConvergenceMonitor.report
CONTINUE, CONVERGED, MAX_ITER, DECREASED, NON_FINITE = (
    'continue', 'converged', 'max_iter', 'decreased', 'non_finite')


@dataclass
class ConvergenceMonitor:
    """Per-iteration record of an EM run.

    ``history[i]``: log-likelihood of the parameters after i M-steps (``history[0]`` is the
    initialization); ``objective_history[i]``: the penalized objective (log-likelihood + log-priors
    of the regularizers) that EM maximizes and which never decreases; convergence is declared
    when its gain per transition falls below ``tol``.
    """
    tol: float
    max_iter: int
    history: List[float] = field(default_factory=list)
    objective_history: List[float] = field(default_factory=list)
    converged: bool = False
    n_iter: int = 0
    reseeded: List[dict] = field(default_factory=list)   # {'iteration', 'phase', 'weight'}
    decreased: bool = False                             # safety net fired (should never)
    elapsed: float = 0.0
    n_samples: int = 0
    initial_params: Optional[StarParams] = field(default=None, repr=False)

    _reseeded_at: int = field(default=-2, repr=False)   # iteration that re-seeded phases

    @property
    def log_likelihood(self) -> float:
        return self.history[-1] if self.history else float('nan')

    def report(self, iteration: int, log_likelihood: float, objective: float) -> str:
        """The verdict on the parameters after ``iteration`` M-steps: ``NON_FINITE`` or
        ``DECREASED`` (rejected: the previous parameters stay), else the values are recorded
        and the verdict is ``CONVERGED`` (the objective gained < ``tol`` per transition),
        ``MAX_ITER`` or ``CONTINUE``.  Right after a re-seeding neither a decrease nor a small
        gain counts (the re-seeded posterior is no EM step)."""
        if not math.isfinite(objective):
            return NON_FINITE
        prev = self.objective_history[-1] if self.objective_history else None
        checked = prev is not None and self._reseeded_at != iteration - 1
        if checked and objective < prev - 1e-9 * max(1.0, abs(prev)):
            return DECREASED     # cannot happen for exact M-steps
        self.history.append(log_likelihood)
        self.objective_history.append(objective)
        if checked and objective - prev < self.tol * self.n_samples:
            self.converged = True
            return CONVERGED
        return MAX_ITER if iteration >= self.max_iter else CONTINUE

    def record_reseeds(self, events: list[dict]) -> None:
        """Phases re-seeded (or, ``n_seed`` 0, found empty and left) before the M-step of
        the events' ``iteration``."""
        for e in events:
            self.reseeded.append(e)
            if e['n_seed'] > 0:
                self._reseeded_at = e['iteration']

    def to_dict(self) -> dict:
        return {'tol': self.tol, 'max_iter': self.max_iter, 'history': list(self.history),
                'objective_history': list(self.objective_history), 'converged': self.converged,
                'n_iter': self.n_iter, 'reseeded': list(self.reseeded),
                'decreased': self.decreased, 'elapsed': self.elapsed}


def run_em(params: StarParams, e_step: Callable, m_step: Callable, log_prior: Callable,
           monitor: ConvergenceMonitor, callback: Optional[Callable] = None,
           reseed: Optional[Callable] = None):
    """The EM loop of every fit (single-process and sharded): E-step, the monitor's verdict,
    re-seeding, M-step, until the monitor says converged or the iterations run out.

    ``e_step(params) -> (log_likelihood, statistics)``; ``reseed(statistics, iteration) ->
    (statistics, events)`` (optional); ``m_step(params, statistics) -> params``; ``callback(iteration,
    log_likelihood)`` after every accepted E-step.  Returns ``(params, statistics)``: the
    statistics of ``params``' E-step, None where a rejected step sent EM back to the previous
    parameters.
    """
    t0 = time.perf_counter()
    prev, it = None, 0
    while True:
        ll, stats = e_step(params)
        obj = ll + log_prior(params)
        verdict = monitor.report(it, ll, obj)
        if verdict in (NON_FINITE, DECREASED):
            if prev is None:
                raise FloatingPointError('EM: non-finite log-likelihood at the initial parameters')
            monitor.decreased = True
            warnings.warn('EM: non-finite objective; keeping the previous parameters'
                          if verdict == NON_FINITE else
                          f'EM: objective decreased at iteration {it} '
                          f'({monitor.objective_history[-1]:.6g} -> {obj:.6g}); keeping the '
                          f'previous parameters')
            params, stats = prev, None
            break
        if callback is not None:
            callback(it, ll)
        if verdict != CONTINUE:
            break
        if reseed is not None:
            stats, events = reseed(stats, it)
            monitor.record_reseeds(events)
        prev = params
        params = m_step(params, stats)
        it += 1
    monitor.n_iter = it
    monitor.elapsed = time.perf_counter() - t0
    return params, stats


def feature_scaling(phi_raw: np.ndarray, bias_mask: np.ndarray):
    """(mean, scale) standardizing the non-constant feature columns (two passes of sums, as
    :func:`feature_scaling_from_sums` does for shards)."""
    n, total = phi_raw.shape[0], phi_raw.sum(0)
    centred = phi_raw - total / max(n, 1)
    return feature_scaling_from_sums(n, total, (centred * centred).sum(0), bias_mask)


def feature_scaling_from_sums(n: int, total: np.ndarray, centred_sq: np.ndarray, bias_mask):
    """(mean, scale) from the row count, the column sums and the sums of squares about the
    mean (sums over shards add up; the second pass needs the mean of the first)."""
    mean = total / max(n, 1)
    scale = np.sqrt(centred_sq / max(n, 1))
    const = np.asarray(bias_mask, bool) | (scale <= 1e-12 * np.maximum(1.0, np.abs(mean)))
    mean = np.where(const, 0.0, mean)
    scale = np.where(const, 1.0, scale)
    return mean, scale


def kmeans(X: np.ndarray, K: int, rng, max_fit: int = 5000) -> np.ndarray:
    """k-means++ (scipy's kmeans2) on at most ``max_fit`` random points; labels of all (N,)."""
    from scipy.cluster.vq import kmeans2, vq
    N = X.shape[0]
    Xf = X[rng.choice(N, max_fit, replace=False)] if N > max_fit else X
    C, _ = kmeans2(Xf, K, iter=30, minit='++', missing='raise', rng=rng)
    return vq(X, C, check_finite=False)[0].astype(np.int64)


def arhmm_params_from_star(star: StarParams, batch: PackedBatch) -> StarParams:
    """ARHMM parameters with ``star``'s dynamics and its data-averaged transition
    probabilities (any state-dependent transitions)."""
    if not star.transitions.state_dependent:
        raise ValueError('arhmm_params_from_star: expected state-dependent transitions')
    return star.arhmm_from_batch(batch)


class EMProblem:
    """Everything EM needs about one data set, computed once: design matrices, features.

    ``transitions`` and ``initial`` are component instances (components/base.py) with their
    hyperparameters, ``dynamics`` a GaussianDynamics; no branch here knows their kind.
    """

    def __init__(self, batch: PackedBatch, K: int, dynamics: GaussianDynamics, initial,
                 transitions, feature_matrix, feature_offset, bias_mask,
                 min_phase_weight: float = 1.0, dynamics_scaling=None,
                 n_threads: Optional[int] = 1, feature_ops=None):
        self.batch, self.K = batch, K
        # the row blocks and threads of the E- and M-steps (parallel.py); None: one block
        self.parallel = parallel.plan_for(batch, n_threads)
        self.kind = transitions.name
        self.dyn, self.initial, self.trans = dynamics, initial, transitions
        # dynamics_scaling: that of all shards when this batch is one shard of a larger fit
        self.dd: DynamicsData = dynamics.prepare(batch, K, dynamics_scaling)
        self.feature_matrix = np.asarray(feature_matrix, float)
        self.feature_offset = np.asarray(feature_offset, float)
        self.feature_ops = feature_ops          # (d, 4) or None: linear (featuremap.py)
        # the features of the observed states: computed once, nonlinear ones too
        self.phi_raw = featuremap.evaluate(batch.states, self.feature_matrix,
                                           self.feature_offset, feature_ops)
        self.bias_mask = np.asarray(bias_mask, bool)
        self.min_phase_weight = float(min_phase_weight)
        # [s' - s, s, a, 1]: the emissions of every iteration are one product with it
        self.emission_regressors = emission_regressors(batch.states, batch.actions,
                                                       batch.next_states)
        self._phi_key = None
        self._work = None

    # ------------------------------------------------------------------ model terms
    def std_phi(self, params: StarParams) -> np.ndarray:
        """Standardized features of every row, cached (they change only with the scaling)."""
        key = (params.feature_mean.tobytes(), params.feature_scale.tobytes())
        if key != self._phi_key:
            self._phi = (self.phi_raw - params.feature_mean) / params.feature_scale
            self._phi_key = key
        return self._phi

    def std_phi2(self, params: StarParams):
        """Pairwise products of the standardized features of rows S..N-1 (the softmax
        Hessians), cached like :meth:`std_phi`; None for state-independent transitions."""
        if not self.trans.state_dependent:
            return None
        phi = self.std_phi(params)
        if getattr(self, '_phi2_of', None) is not phi:
            self._phi2 = feature_products(phi[self.batch.n_seq:])
            self._phi2_of = phi
        return self._phi2

    def log_emissions(self, params: StarParams) -> np.ndarray:
        b = self.batch
        if self._work is None:
            self._work = np.empty((b.n_samples, self.K * b.states.shape[1]))
        return emission_log_likelihoods(params, b.states, b.actions, b.next_states,
                                        self.emission_regressors, self._work)

    def initial_log(self, params: StarParams) -> np.ndarray:
        return self.initial.log_probs(params.component_arrays,
                                      self.std_phi(params)[:self.batch.n_seq])

    def transition(self, params: StarParams) -> np.ndarray:
        return self.trans.probs(params.component_arrays, self.std_phi(params)[self.batch.n_seq:])

    def log_prior(self, params: StarParams) -> float:
        comp = params.component_arrays
        prior = (self.dyn.log_prior(params, self.dd) + self.initial.log_prior(comp)
                 + self.trans.log_prior(comp))
        if self.trans.sticky:
            point = sticky_point(self.std_phi(params)[self.batch.n_seq:])
            prior += self.trans.sticky_log_prior(comp, point)
        return prior

    # ------------------------------------------------------------------ E and M
    def e_step(self, params: StarParams):
        if self.parallel is not None:
            return blocked_e_step(self.parallel, self, params)
        log_E = self.log_emissions(params)
        post = posterior(self.batch, self.initial_log(params), self.transition(params), log_E)
        return post, log_E

    def m_step(self, params: StarParams, post: Posterior) -> StarParams:
        S = self.batch.n_seq
        phi = self.std_phi(params)
        comp = params.component_arrays
        with parallel.active(self.parallel):      # the sums over rows by blocks, in threads
            # (the dynamics solve and the initial-phase regression after the moments are
            # small and run in this thread: side by side in two they took longer, as both
            # are mostly Python holding the GIL)
            upd = self.dyn.m_step(params, self.dd, post.gamma)
            upd.update(self.initial.m_step(comp, phi[:S], post.gamma[:S]))
            if self.batch.n_samples > S:
                # the blocked path forms the feature products per chunk (softmaxkernels)
                phi2 = None if self.parallel is not None else self.std_phi2(params)
                upd.update(self.trans.m_step(comp, phi[S:], post.xi, phi2=phi2))
        return params.replace(**upd)

    def reseed(self, post: Posterior, log_E: np.ndarray):
        """Re-seed phases whose occupancy fell below ``min_phase_weight``; returns
        (posterior, list of events): a copy of ``post`` whose gamma (and the xi of pairs
        ending in a seeded sample) assign the seed samples to the dead phase, so the next
        M-step refits it there."""
        occ = np.ones(post.gamma.shape[0]) @ post.gamma    # ~20x gamma.sum(0) on (N, K) rows
        dead = np.flatnonzero(occ < self.min_phase_weight)
        if dead.size == 0 or dead.size == self.K:
            return post, []
        gamma = post.gamma.copy()
        N = gamma.shape[0]
        p = self.dd.X.shape[1]
        n_seed = int(min(N, max(4 * p, 0.05 * N / self.K)))
        # worst explained samples under the current mixture
        score = (np.log(np.maximum(gamma, 1e-300)) + log_E).max(1)
        taken = np.zeros(N, bool)
        events = []
        for k in dead:
            cand = np.argsort(np.where(taken, np.inf, score))[:n_seed]
            taken[cand] = True
            gamma[cand] = 0.0
            gamma[cand, k] = 1.0
            events.append({'phase': int(k), 'weight': float(occ[k]), 'n_seed': int(n_seed)})
        xi = post.xi
        if self.batch.n_samples > self.batch.n_seq:
            # pairs ending in a seeded sample switch to the seeded phase
            S = self.batch.n_seq
            rows = np.flatnonzero(taken[S:])
            if rows.size:
                xi = xi.copy()
                src = xi[rows].sum(2)                           # (r, K) marginal of rho_{t-1}
                xi[rows] = 0.0
                tgt = gamma[S + rows]                          # one-hot seeded phase
                xi[rows] = src[:, :, None] * tgt[:, None, :]
        return Posterior(gamma, xi, post.log_likelihood, post.alpha), events

    # ------------------------------------------------------------------ the loop
    def run(self, params: StarParams, tol: float, max_iter: int,
            callback: Optional[Callable] = None, monitor: ConvergenceMonitor | None = None):
        """EM from ``params`` on this data set (:func:`run_em`, with re-seeding); returns
        (params, monitor) and keeps the final posterior in ``last_posterior`` (None where
        EM went back to the previous parameters)."""
        mon = monitor or ConvergenceMonitor(tol, max_iter)
        mon.n_samples = self.batch.n_samples

        def e_step(p):
            post, log_E = self.e_step(p)
            return float(post.log_likelihood.sum()), (post, log_E)

        def reseed(stats, iteration):
            post, events = self.reseed(*stats)
            for e in events:
                e['iteration'] = iteration
            return (post, stats[1]), events

        params, stats = run_em(params, e_step, lambda p, stats: self.m_step(p, stats[0]),
                               self.log_prior, mon, callback, reseed)
        self.last_posterior = None if stats is None else stats[0]
        return params, mon

    # ------------------------------------------------------------------ initialization
    def base_params(self, mean, scale, D, Sigma) -> StarParams:
        """Parameters with dynamics D (internal coefficients) and the components' neutral,
        sticky start (p(stay) = 0.9 through the bias feature where the kind allows)."""
        n, m = self.batch.states.shape[1], self.batch.actions.shape[1]
        K, d = self.K, self.phi_raw.shape[1]
        dyn = self.dyn.to_params(D, n, m, self.dd)
        const = featuremap.constant_outputs(self.feature_matrix, self.feature_offset,
                                            self.feature_ops)[1]
        bias = np.flatnonzero(self.bias_mask & (const != 0))
        comp = self.trans.default_arrays(K, d, int(bias[0]) if bias.size else None,
                                         float(const[bias[0]]) if bias.size else 1.0)
        comp.update(self.initial.default_arrays(K, d))
        return StarParams.create(kind=self.kind, A=dyn['A'], B=dyn['B'], c=dyn['c'], Sigma=Sigma,
                                 feature_matrix=self.feature_matrix,
                                 feature_offset=self.feature_offset,
                                 feature_ops=self.feature_ops, feature_mean=mean,
                                 feature_scale=scale, **comp)

    def init_random(self, rng, mean, scale) -> StarParams:
        """The paper's initialization: random B (and offsets) around a global fit."""
        dd = self.dd
        N = dd.X.shape[0]
        D, Sig = self.dyn.fit_phase(dd, np.ones(N))
        n, m = self.batch.states.shape[1], self.batch.actions.shape[1]
        ystd = dd.Y.std(0) + np.sqrt(dd.floor)
        a_rms = np.sqrt(np.mean(self.batch.actions ** 2, 0))
        a_rms = np.where(a_rms > 0, a_rms, 1.0)
        Ds = np.repeat(D[None], self.K, 0)
        bcol = n if self.dyn.layout == 'full' else 0
        Ds[:, :, bcol:bcol + m] = rng.standard_normal((self.K, n, m)) * (ystd[:, None] / a_rms[None, :])
        return self.base_params(mean, scale, Ds, np.repeat(Sig[None], self.K, 0))

    def params_from_labels(self, labels: np.ndarray, mean, scale, rng) -> StarParams:
        K, b = self.K, self.batch
        S = b.n_seq
        gamma = np.eye(K)[labels]
        base = self.init_random(rng, mean, scale)
        xi = gamma[b.prev_index][:, :, None] * gamma[S:][:, None, :]
        # a little smoothing so that unseen transitions are not impossible
        xi = 0.98 * xi + 0.02 / (K * K)
        post = Posterior(gamma, xi, np.zeros(S), gamma)
        occ = gamma.sum(0)
        for k in np.flatnonzero(occ < 1):   # empty cluster: seed from random samples
            idx = rng.choice(gamma.shape[0], size=min(gamma.shape[0], 10), replace=False)
            gamma[idx] = 0.0
            gamma[idx, k] = 1.0
        return self.m_step(base, post)

    def _hard_em(self, labels: np.ndarray, rng, n_refine: int):
        """Hard EM: per-phase regressions <-> sticky Viterbi segmentation.

        Returns (labels, score) with score the Viterbi log-probability of the final
        segmentation under the sticky chain (comparable across starting labelings)."""
        dd, b, K = self.dd, self.batch, self.K
        N = dd.X.shape[0]
        S = b.n_seq
        logP = np.log(np.where(np.eye(K, dtype=bool), 0.9, 0.1 / max(K - 1, 1))) if K > 1 \
            else np.zeros((1, 1))    # the sticky chain of the segmentation
        log_pi = np.full((S, K), -math.log(K))
        score = -np.inf
        rows = self.dyn.switching_rows(dd.Y.shape[1])       # the rows that tell phases apart
        for _ in range(n_refine):
            gamma = np.eye(K)[labels]
            occ = np.bincount(labels, minlength=K).astype(float)   # gamma.sum(0), exactly
            for k in np.flatnonzero(occ < 2):
                idx = rng.choice(N, size=min(N, 4 * dd.X.shape[1]), replace=False)
                gamma[idx] = 0.0
                gamma[idx, k] = 1.0
            if self.parallel is None:
                logE = self._segment_log_densities(gamma, rows)
            else:
                logE = self._blocked_segment_log_densities(gamma, rows)
            vit = viterbi(b, log_pi, logP, logE)
            changed = np.count_nonzero(vit.path != labels)
            labels, score = vit.path, float(vit.log_prob.sum())
            if changed <= 1e-3 * N:
                break
        return labels, score

    def _segment_log_densities(self, gamma: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """(N, K) log-densities of every row's switching ``rows`` under each phase's
        regression fitted to the hard assignment ``gamma`` (N, K) (the segmentation's
        emissions), one phase at a time."""
        dd, K = self.dd, self.K
        logE = np.empty((dd.X.shape[0], K))
        for k in range(K):
            Dk, Sk = self.dyn.fit_phase(dd, gamma[:, k])
            Dk, Sk = Dk[rows], Sk[np.ix_(rows, rows)]
            r = dd.Y[:, rows] - dd.X @ Dk.T
            Lc = np.linalg.cholesky(Sk)
            z = r @ np.linalg.inv(Lc).T
            z *= z
            logE[:, k] = z @ np.full(z.shape[1], -0.5) - np.log(np.diag(Lc)).sum()
        return logE

    def _blocked_segment_log_densities(self, gamma: np.ndarray, rows: np.ndarray):
        """:meth:`_segment_log_densities` on the plan's threads: the phases' moments in one
        blocked pass (``GaussianDynamics.moments``), and the log-densities by row runs as
        the E-step's emissions are (``dynamicskernels.emission_log_density_rows`` on
        [X, Y] feature-major, with G_k = L_k^-1 [-D_k, the rows of Y])."""
        from .dynamicskernels import emission_log_density_rows
        dd, K, plan = self.dd, self.K, self.parallel
        p = dd.X.shape[1]
        nr = rows.shape[0]
        with parallel.active(plan):
            M, wsum = self.dyn.moments(dd, gamma)
        G = np.zeros((K * nr, dd.XY.shape[1]))
        logc = np.empty(K)
        for k in range(K):
            Dk, Sk = self.dyn.solve_moments(M[k], float(wsum[k]), dd)
            Lc = np.linalg.cholesky(Sk[np.ix_(rows, rows)])
            Li = np.linalg.inv(Lc)
            G[k * nr:(k + 1) * nr, :p] = -Li @ Dk[rows]
            G[k * nr:(k + 1) * nr, p + rows] = Li
            logc[k] = -np.log(np.diag(Lc)).sum()
        XYT = dd.XY.T                                       # free: XY is column-major
        logE = np.empty((dd.X.shape[0], K))
        plan.map_row_runs(lambda a, z: emission_log_density_rows(XYT, G, logc, nr, a, z, logE),
                          logE.shape[0])
        return logE

    def _random_blocks(self, rng, mean_len: float = 10.0) -> np.ndarray:
        """Random piecewise-constant labels (blocks of geometric length) in packed order."""
        b, K = self.batch, self.K
        labels = np.empty(b.n_samples, dtype=np.int64)
        for i in range(b.n_seq):
            T = int(b.lengths[i])
            n_blocks = T // 2 + 1
            lens = rng.geometric(1.0 / mean_len, size=n_blocks)
            lab = np.repeat(rng.integers(K, size=n_blocks), lens)
            while lab.size < T:
                lab = np.r_[lab, lab]
            labels[b.rows_of(i)] = lab[:T]
        return labels

    def init_kmeans(self, rng, mean, scale, n_refine: int = 10, n_candidates: int = 4) -> StarParams:
        """Segment-and-regress: hard EM (per-phase regressions <-> sticky Viterbi segmentation)
        from several starting labelings -- k-means on the standardized residuals of one global
        regression, and random piecewise-constant segmentations -- keeping the best."""
        dd, K = self.dd, self.K
        N = dd.X.shape[0]
        D, _ = self.dyn.fit_phase(dd, np.ones(N))
        rows = self.dyn.switching_rows(dd.Y.shape[1])
        R = (dd.Y - dd.X @ D.T)[:, rows]
        R = R / (R.std(0) + np.sqrt(dd.floor[rows]))
        try:
            first = kmeans(R, K, rng)
        except ClusterError:        # fewer distinct residuals than phases (data standing still)
            first = self._random_blocks(rng)
        starts = [first] + [self._random_blocks(rng) for _ in range(n_candidates - 1)]
        best, best_score = None, -np.inf
        for lab in starts:
            lab, score = self._hard_em(lab, rng, n_refine)
            if score > best_score:
                best, best_score = lab, score
        return self.params_from_labels(best, mean, scale, rng)
