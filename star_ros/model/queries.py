"""What a fitted StarModel answers: log-likelihoods, filtered / smoothed phase posteriors,
Viterbi paths, samples and the online filter.

Plain functions of the fitted parameters (:class:`~star_ros.model.params.StarParams`) and
the data, nothing else: each reads top to bottom from the trajectories to the answer.
:class:`star_ros.model.model.StarModel`'s query methods are one-line calls of these with its
``check_fitted()`` parameters (the batch functions limit BLAS threads).  Functions taking
``trajectory`` accept one ``(states, actions)`` pair (one array out) or a list (a list out).
"""
from __future__ import annotations

import numpy as np

from . import hmm
from . import inference as inf
from .data import as_trajectories, is_single, pack
from .online import OnlineFilter
from .params import StarParams
from .threads import blas_limited

__all__ = ['NotFittedError', 'log_likelihoods', 'filter', 'predict_proba', 'posterior',
           'predict', 'sample', 'online_filter', 'filter_init', 'filter_step']


class NotFittedError(RuntimeError):
    """The model has no parameters yet (call fit or use StarModel.from_params)."""


def model_terms(p: StarParams, trajectories, log_transitions: bool = False):
    """(batch, log_pi, trans, log_E) of validated trajectories, in the argument order of
    hmm.hmm_filter / hmm_smoother / hmm_viterbi; ``log_transitions``: log trans (Viterbi)."""
    batch = pack(as_trajectories(trajectories, p.n_state, p.n_action))
    S = batch.n_seq
    log_pi = inf.initial_log_probs(p, batch.states[:S])
    trans = (inf.transition_log_probs if log_transitions else inf.transition_probs)(
        p, batch.states[S:])
    log_E = inf.emission_log_likelihoods(p, batch.states, batch.actions, batch.next_states)
    return batch, log_pi, trans, log_E


def _single_or_many(trajectories, fn):
    if is_single(trajectories):
        return fn([trajectories])[0]
    return fn(trajectories)


@blas_limited
def log_likelihoods(p: StarParams, trajectories) -> np.ndarray:
    """(S,) log p(s_1..s_T | s_0, a) per trajectory, input order."""
    batch, *terms = model_terms(p, trajectories)
    return hmm.hmm_filter(batch, *terms).log_likelihood[batch.rank]


@blas_limited
def filter(p: StarParams, trajectory):
    """(T, K) filtered p(rho_t | s_0..s_{t+1}, a_0..a_t) (a list in, a list out)."""
    def run(trajs):
        batch, *terms = model_terms(p, trajs)
        return batch.unpack(hmm.hmm_filter(batch, *terms).alpha)
    return _single_or_many(trajectory, run)


@blas_limited
def predict_proba(p: StarParams, trajectory):
    """(T, K) smoothed p(rho_t | s_0..s_T, a) (a list in, a list out)."""
    def run(trajs):
        batch, *terms = model_terms(p, trajs)
        return batch.unpack(hmm.hmm_smoother(batch, *terms).gamma)
    return _single_or_many(trajectory, run)


@blas_limited
def posterior(p: StarParams, trajectories):
    """Full forward-backward result on the packed batch: (batch, Posterior)."""
    batch, *terms = model_terms(p, trajectories)
    return batch, hmm.hmm_smoother(batch, *terms)


@blas_limited
def predict(p: StarParams, trajectory):
    """(T,) Viterbi phase path (a list in, a list out)."""
    def run(trajs):
        batch, *terms = model_terms(p, trajs, log_transitions=True)
        return batch.unpack(hmm.hmm_viterbi(batch, *terms).path)
    return _single_or_many(trajectory, run)


def sample(p: StarParams, s0, actions, n_samples: int = 1, rng=None):
    """Sample ``n_samples`` trajectories forward from ``s0`` under ``actions`` (T, m).

    Returns (states (n_samples, T+1, n), phases (n_samples, T)).
    """
    return inf.sample_trajectories(p, s0, actions, n_samples, rng)


def online_filter(p: StarParams) -> OnlineFilter:
    """An :class:`OnlineFilter` of the parameters (for live use)."""
    return OnlineFilter(p)


def filter_init(p: StarParams) -> inf.FilterState:
    return inf.filter_init(p)


def filter_step(fs: inf.FilterState, s_k, a_k) -> inf.FilterResult:
    return fs.filter.update(fs, s_k, a_k)
