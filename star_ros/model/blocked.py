"""The EM iteration over the fixed row blocks of an :class:`~star_ros.model.parallel.EMPlan`:
the E-step (emissions, transition probabilities, the range smoother per thread) and the
M-step's sums over rows (dynamics moments, softmax-regression values, gradients and
Hessians), each block computed by one thread, the blocks' sums added in block order.
"""
from __future__ import annotations

import numpy as np

from .components.dynamics import emission_whitening
from .hmm import Posterior, posterior
from .parallel import EMPlan

__all__ = ['blocked_e_step']


class _Scratch:
    """Work arrays of the E-step, kept between iterations (the outputs are new each time)."""

    def __init__(self, N: int, K: int):
        self.E = np.empty((N, K))
        self.row_max = np.empty(N)
        self.scale = np.empty(N)
        self.vsum = np.empty(N)
        self.beta = np.empty((N, K))


def _scratch(plan: EMPlan, N: int, K: int) -> _Scratch:
    s = plan._work
    if s is None or s.E.shape != (N, K):
        s = plan._work = _Scratch(N, K)
    return s


def _transition_probs(plan: EMPlan, prob, params) -> np.ndarray:
    """(N-S, K, K) transition probabilities, the rows of a thread in one compiled call on the
    features stored feature-major (those of the M-step's regressions); the (K, K) matrix of
    a stationary component."""
    if not prob.trans.state_dependent:
        return prob.transition(params)
    from .softmaxkernels import transition_probs_rows
    b, K = prob.batch, prob.K
    S = b.n_seq
    PhiT = plan.feature_major(prob.std_phi(params)[S:])
    W = np.ascontiguousarray(prob.trans.logit_weights(params.component_arrays),
                             dtype=float).reshape(K * K, -1)
    out = np.empty((b.n_samples - S, K, K))
    plan.map_row_runs(lambda a, z: transition_probs_rows(PhiT, W, K, a, z, out),
                      b.n_samples - S)
    return out


def blocked_e_step(plan: EMPlan, prob, params):
    """(Posterior, log_E (N, K)) of ``prob`` (an EMProblem) at ``params``: the E-step of
    ``EMProblem.e_step`` with every stage split over the plan's threads."""
    from .dynamicskernels import emission_log_density_rows
    from .rangekernels import posterior_range, shifted_exp_into
    b, K = prob.batch, prob.K
    N, S, n = b.n_samples, b.n_seq, b.states.shape[1]
    w = _scratch(plan, N, K)
    G, logc = emission_whitening(params)
    JT = plan.feature_major(prob.emission_regressors)
    log_E = np.empty((N, K))

    def emissions(a, z):
        emission_log_density_rows(JT, G, logc, n, a, z, log_E)
        shifted_exp_into(log_E[a:z], w.E[a:z], w.row_max[a:z])
        w.beta[a:z] = 1.0
    plan.map_row_runs(emissions, N)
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
