"""Model terms of a phase model on a batch (arrays in, arrays out), sampling, and the
function-style online filter kept for existing callers.

The terms feed the array-only recursions of :mod:`star_ros.model.hmm`:
``initial_log_probs`` (S, K), ``transition_probs`` / ``transition_log_probs`` ((N, K, K), or
(K, K) for a stationary matrix) and ``emission_log_likelihoods`` (N, K).  Conventions (see
``docs/architecture.md``): a trajectory with T transitions has states s_0..s_T and actions
a_0..a_{T-1}; phase rho_t governs s_t -> s_{t+1}.
"""
from __future__ import annotations

import numpy as np

from .components import emission_log_likelihoods
from .hmm import (ForwardResult, Posterior, ViterbiResult, forward, forward_log,
                  hmm_filter, hmm_smoother, hmm_viterbi, posterior, viterbi)
from .numerics import design
from .online import FilterResult, FilterState, OnlineFilter
from .params import StarParams

__all__ = [
    'emission_log_likelihoods', 'initial_log_probs', 'transition_probs', 'transition_log_probs',
    'std_features', 'ForwardResult', 'Posterior', 'ViterbiResult', 'forward',
    'posterior', 'viterbi', 'forward_log', 'hmm_filter', 'hmm_smoother', 'hmm_viterbi',
    'sample_trajectories', 'OnlineFilter', 'FilterState', 'FilterResult', 'filter_init',
    'filter_step',
]


def std_features(params: StarParams, states: np.ndarray) -> np.ndarray:
    """(N, d) standardized features phi~(s)."""
    return params.std_features(states)


def initial_log_probs(params: StarParams, states0: np.ndarray) -> np.ndarray:
    """(S, K) log p(rho_0 = k | s_0) for a batch of initial states."""
    return params.initial.log_probs(params.component_arrays, params.std_features(states0))


def transition_log_probs(params: StarParams, states: np.ndarray) -> np.ndarray:
    """log p(rho_t = j | rho_{t-1} = i, s_t): (N, K, K), or (K, K) if state-independent."""
    return params.transitions.log_probs(params.component_arrays, params.std_features(states))


def transition_probs(params: StarParams, states: np.ndarray) -> np.ndarray:
    """p(rho_t = j | rho_{t-1} = i, s_t): (N, K, K), or (K, K) if state-independent."""
    return params.transitions.probs(params.component_arrays, params.std_features(states))


def sample_trajectories(params: StarParams, s0: np.ndarray, actions: np.ndarray,
                        n_samples: int, rng=None, phase_prior=None):
    """Sample phases and states forward from ``s0`` under a fixed action sequence.

    The paper's Fig. 4 protocol: ``rho_0 ~ p(rho_0 | s_0)``; for t = 0..T-1
    ``s_{t+1} ~ N(A s_t + B a_t + c, Sigma)`` in phase rho_t, then
    ``rho_{t+1} ~ p(rho_{t+1} | rho_t, s_{t+1})``.  Returns states (n_samples, T+1, n) and
    phases (n_samples, T).  ``phase_prior`` (K,): draw rho_0 from it instead of the
    initial-phase model (a forecast from the middle of an episode, :mod:`.forecast`).
    """
    rng = np.random.default_rng(rng)
    s0 = np.asarray(s0, dtype=float)
    actions = np.asarray(actions, dtype=float)
    if actions.ndim == 1:
        actions = actions[:, None]
    K, n = params.n_phases, params.n_state
    if s0.shape != (n,):
        raise ValueError(f'sample: s0 must have shape ({n},), got {s0.shape}')
    if actions.ndim != 2 or actions.shape[1] != params.n_action:
        raise ValueError(f'sample: actions must have shape (T, {params.n_action}), got {actions.shape}')
    if not (np.all(np.isfinite(s0)) and np.all(np.isfinite(actions))):
        raise ValueError('sample: s0/actions contain NaN or inf')
    T = actions.shape[0]
    Ns = int(n_samples)
    G = params.dynamics_matrix()                      # (K, n, p)
    L = np.linalg.cholesky(params.Sigma)              # (K, n, n)
    states = np.empty((Ns, T + 1, n))
    phases = np.empty((Ns, T), dtype=np.int64)
    states[:, 0] = s0
    s = np.broadcast_to(s0, (Ns, n)).copy()

    def draw(p):                                      # p (Ns, K) rows sum to 1
        u = rng.random((p.shape[0], 1))
        return np.minimum((np.cumsum(p, 1) < u).sum(1), K - 1)

    if phase_prior is None:
        p0 = np.exp(initial_log_probs(params, s))
    else:
        p0 = np.broadcast_to(np.asarray(phase_prior, dtype=float) / np.sum(phase_prior), (Ns, K))
    rho = draw(p0)
    for t in range(T):
        phases[:, t] = rho
        x = design(s, np.broadcast_to(actions[t], (Ns, params.n_action)))
        mean = np.einsum('sij,sj->si', G[rho], x)
        noise = np.einsum('sij,sj->si', L[rho], rng.standard_normal((Ns, n)))
        s = mean + noise
        states[:, t + 1] = s
        if t + 1 < T:
            P = transition_probs(params, s)
            prow = P[rho] if P.ndim == 2 else P[np.arange(Ns), rho]
            rho = draw(prow)
    return states, phases


# ============================================================================ online filter
def filter_init(params: StarParams) -> FilterState:
    """A fresh filter state (start of an episode); prefer ``OnlineFilter(params)``."""
    return OnlineFilter(params).initial_state()


def filter_step(params: StarParams, fs: FilterState, s_k, a_k) -> FilterResult:
    """Consume model step k; ``fs`` comes from :func:`filter_init` (or a previous result's
    ``state``) for these ``params``.  Prefer ``OnlineFilter(params).step(s, a)``."""
    f = fs.filter
    if params is not f.params:
        raise ValueError('filter_step: params are not the ones this filter state was made '
                         'for (filter_init(params)); use OnlineFilter(params)')
    return f.update(fs, s_k, a_k)
