"""What a fitted StarModel answers: log-likelihoods, filtered / smoothed phase posteriors,
Viterbi paths, samples and the online filter.

:class:`FittedModelQueries` is a base class of :class:`star_ros.model.model.StarModel`;
every query needs ``params_`` (:meth:`~FittedModelQueries.check_fitted`).
"""
from __future__ import annotations

import numpy as np

from . import hmm
from . import inference as inf
from .data import as_trajectories, is_single, pack
from .online import OnlineFilter
from .params import StarParams
from .threads import blas_limited

__all__ = ['FittedModelQueries', 'NotFittedError']


class NotFittedError(RuntimeError):
    """The model has no parameters yet (call fit or use StarModel.from_params)."""


class FittedModelQueries:
    """Inference with the fitted parameters ``params_`` (batch methods limit BLAS threads)."""

    def check_fitted(self) -> StarParams:
        p = getattr(self, 'params_', None)
        if p is None:
            raise NotFittedError('this StarModel is not fitted; call fit() or from_params()')
        return p

    def _model_terms(self, trajectories, log_transitions: bool = False):
        """(batch, log_pi, trans, log_E) of validated trajectories, in the argument order of
        inf.forward / inf.posterior / inf.viterbi; ``log_transitions``: log trans (Viterbi)."""
        p = self.check_fitted()
        batch = pack(as_trajectories(trajectories, p.n_state, p.n_action))
        S = batch.n_seq
        log_pi = inf.initial_log_probs(p, batch.states[:S])
        trans = (inf.transition_log_probs if log_transitions else inf.transition_probs)(
            p, batch.states[S:])
        log_E = inf.emission_log_likelihoods(p, batch.states, batch.actions, batch.next_states)
        return batch, log_pi, trans, log_E

    @blas_limited
    def log_likelihoods(self, trajectories) -> np.ndarray:
        """(S,) log p(s_1..s_T | s_0, a) per trajectory, input order."""
        batch, *terms = self._model_terms(trajectories)
        return hmm.hmm_filter(batch, *terms).log_likelihood[batch.rank]

    def score(self, trajectories) -> float:
        """Total log-likelihood of the trajectories (sum over trajectories)."""
        return float(self.log_likelihoods(trajectories).sum())

    def _single_or_many(self, trajectories, fn):
        if is_single(trajectories):
            return fn([trajectories])[0]
        return fn(trajectories)

    @blas_limited
    def filter(self, trajectory):
        """(T, K) filtered p(rho_t | s_0..s_{t+1}, a_0..a_t) (a list in, a list out)."""
        def run(trajs):
            batch, *terms = self._model_terms(trajs)
            return batch.unpack(hmm.hmm_filter(batch, *terms).alpha)
        return self._single_or_many(trajectory, run)

    @blas_limited
    def predict_proba(self, trajectory):
        """(T, K) smoothed p(rho_t | s_0..s_T, a) (a list in, a list out)."""
        def run(trajs):
            batch, *terms = self._model_terms(trajs)
            return batch.unpack(hmm.hmm_smoother(batch, *terms).gamma)
        return self._single_or_many(trajectory, run)

    @blas_limited
    def posterior(self, trajectories):
        """Full forward-backward result on the packed batch: (batch, Posterior)."""
        batch, *terms = self._model_terms(trajectories)
        return batch, hmm.hmm_smoother(batch, *terms)

    @blas_limited
    def predict(self, trajectory):
        """(T,) Viterbi phase path (a list in, a list out)."""
        def run(trajs):
            batch, *terms = self._model_terms(trajs, log_transitions=True)
            return batch.unpack(hmm.hmm_viterbi(batch, *terms).path)
        return self._single_or_many(trajectory, run)

    def sample(self, s0, actions, n_samples: int = 1, rng=None):
        """Sample ``n_samples`` trajectories forward from ``s0`` under ``actions`` (T, m).

        Returns (states (n_samples, T+1, n), phases (n_samples, T)).
        """
        return inf.sample_trajectories(self.check_fitted(), s0, actions, n_samples, rng)

    def forecast(self, states, actions, future_actions, n_samples: int = 0, rng=None):
        """Predict ahead from the middle of an episode: filter the prefix ``states``
        s_0..s_t (t+1, n) / ``actions`` a_0..a_{t-1} (t, m), then roll the phase mixture (and
        ``n_samples`` sampled futures) over ``future_actions`` a_t..a_{t+H-1} (H, m).

        Returns a :class:`~star_ros.model.forecast.Forecast`: ``mean`` (H, n) of
        s_{t+1}..s_{t+H}, ``phase_probs`` (H, K), ``samples`` (S, H, n) or None.
        """
        from .forecast import forecast
        return forecast(self, states, actions, future_actions, n_samples, rng)

    def online_filter(self) -> OnlineFilter:
        """An :class:`OnlineFilter` of the fitted parameters (for live use)."""
        return OnlineFilter(self.check_fitted())

    def filter_init(self) -> inf.FilterState:
        return inf.filter_init(self.check_fitted())

    def filter_step(self, fs: inf.FilterState, s_k, a_k) -> inf.FilterResult:
        return fs.filter.update(fs, s_k, a_k)
