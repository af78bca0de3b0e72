"""The EM iteration over the fixed row blocks of an :class:`~star_ros.model.parallel.EMPlan`:
the E-step (emissions, transition probabilities, the range smoother per thread) and the
M-step's sums over rows (dynamics moments, softmax-regression values, gradients and
Hessians), each block computed by one thread, the blocks' sums added in block order.
"""
from __future__ import annotations

import numpy as np

from .components.dynamics import emission_whitening, whitened_emissions
from .components.softmax_regression import SoftmaxRegressionTerms, assemble_hessian
from .hmm import Posterior, posterior
from .parallel import EMPlan, ordered_sum

__all__ = ['blocked_e_step', 'blocked_moments', 'BlockedSoftmaxTerms']


class _Scratch:
    """Work arrays of the E-step, kept between iterations (the outputs are new each time)."""

    def __init__(self, N: int, K: int, n: int):
        self.Z = np.empty((N, K * n))
        self.E = np.empty((N, K))
        self.row_max = np.empty(N)
        self.scale = np.empty(N)
        self.vsum = np.empty(N)
        self.beta = np.empty((N, K))


def _scratch(plan: EMPlan, N: int, K: int, n: int) -> _Scratch:
    s = plan._work
    if s is None or s.E.shape != (N, K) or s.Z.shape[1] != K * n:
        s = plan._work = _Scratch(N, K, n)
    return s


def _transition_probs(plan: EMPlan, prob, params) -> np.ndarray:
    """(N-S, K, K) transition probabilities by row blocks; the (K, K) matrix of a stationary
    component."""
    if not prob.trans.state_dependent:
        return prob.transition(params)
    b, K = prob.batch, prob.K
    S = b.n_seq
    phi = prob.std_phi(params)
    comp = params.component_arrays
    out = np.empty((b.n_samples - S, K, K))

    def block(a, z):
        out[a:z] = prob.trans.probs(comp, phi[S + a:S + z])
    plan.map_rows(block, b.n_samples - S)
    return out


def blocked_e_step(plan: EMPlan, prob, params):
    """(Posterior, log_E (N, K)) of ``prob`` (an EMProblem) at ``params``: the E-step of
    ``EMProblem.e_step`` with every stage split over the plan's blocks."""
    from .rangekernels import posterior_range, shifted_exp_into
    b, K = prob.batch, prob.K
    N, S, n = b.n_samples, b.n_seq, b.states.shape[1]
    w = _scratch(plan, N, K, n)
    G, logc = emission_whitening(params)
    joint = prob.emission_regressors
    log_E = np.empty((N, K))

    def emissions(a, z):
        log_E[a:z] = whitened_emissions(joint[a:z], G, logc, n, w.Z[a:z])
        shifted_exp_into(log_E[a:z], w.E[a:z], w.row_max[a:z])
        w.beta[a:z] = 1.0
    plan.map_rows(emissions, N)
    log_pi = np.ascontiguousarray(prob.initial_log(params), dtype=float)
    trans = np.ascontiguousarray(_transition_probs(plan, prob, params), dtype=float)
    const = trans.ndim == 2
    trans3 = trans[None] if const else trans
    alpha, gamma = np.empty((N, K)), np.empty((N, K))
    xs = np.empty((K, N - S, K))
    ll = np.empty(S)
    smoother = posterior_range(K)
    args = (b.batch_sizes, b.offsets, S, log_pi, w.E, w.row_max, trans3, const)

    def sequences(r):
        return smoother(*args, r[0], r[1], alpha, w.scale, w.vsum, w.beta, ll, gamma, xs)
    ok = plan.team.map(sequences, plan.sequences)
    if not all(ok):      # a normalizer underflowed: the whole batch as hmm.posterior does it
        return posterior(b, log_pi, trans, log_E), log_E
    return Posterior(gamma, xs.transpose(1, 0, 2), ll, alpha), log_E


def blocked_moments(plan: EMPlan, dd, gamma: np.ndarray):
    """``GaussianDynamics.moments`` by row blocks: (M (K, q, q), wsum (K,))."""
    from .components.dynamics import GaussianDynamics
    K = gamma.shape[1]
    q = dd.XY.shape[1]
    wsum = ordered_sum(plan.map_rows(lambda a, z: gamma[a:z].sum(0), gamma.shape[0]))
    rest = int(np.argmax(wsum)) if K > 1 else -1
    phases = [k for k in range(K) if k != rest]

    def block(a, z):
        return np.array([GaussianDynamics.weighted_moment(dd.XY[a:z], gamma[a:z, k])
                         for k in phases]).reshape(len(phases), q, q)
    parts = ordered_sum(plan.map_rows(block, gamma.shape[0]))
    M = np.empty((K, q, q))
    M[phases] = parts
    if rest >= 0:
        M[rest] = dd.XY_moment - parts.sum(0)
    return M, wsum


class BlockedSoftmaxTerms:
    """:class:`SoftmaxRegressionTerms` of all rows as the ordered sum of one per row block
    (each pruned on its own): the same ``value``/``hessian`` interface for
    ``newton_minimize``, the blocks evaluated by the plan's threads."""

    def __init__(self, plan: EMPlan, Phi, L, prune: float = 1e-12, Phi2=None):
        self.plan = plan
        self.K, self.d = L.shape[1], Phi.shape[1]

        def block(a, z):
            return SoftmaxRegressionTerms(Phi[a:z], L[a:z], prune,
                                          None if Phi2 is None else Phi2[a:z])
        self.parts = plan.map_rows(block, Phi.shape[0])
        self.n_rows = sum(t.n_rows for t in self.parts)
        self.weight = float(ordered_sum([t.weight for t in self.parts]))

    def _map(self, fn):
        return self.plan.team.map(fn, self.parts)

    def value(self, w):
        parts = self._map(lambda t: t.value(w))
        return ordered_sum([f for f, _ in parts]), ordered_sum([g for _, g in parts])

    def hessian(self, w):
        T = [m for m in self._map(lambda t: t.hessian_moments(w)) if m is not None]
        if not T:
            return np.zeros((w.size, w.size))
        return assemble_hessian(ordered_sum(T), self.K, self.d, 0.0)
