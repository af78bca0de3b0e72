"""Forecasting from any step of an episode: filter the prefix, then roll the phase mixture
(and, on request, samples) forward under given future actions.

Conventions (``docs/architecture.md``): a prefix with t transitions has states s_0..s_t and
actions a_0..a_{t-1}; phase rho_t governs s_t -> s_{t+1}.  From the prefix the filter gives
``p(rho_t | s_0..s_t, a_0..a_{t-1})`` (at t = 0 the initial-phase model ``p(rho_0 | s_0)``);
the forecast of the H steps s_{t+1}..s_{t+H} under a_t..a_{t+H-1} is

* ``mean``: the mixture rollout ``s_{h+1} = sum_j b_h[j] (A_j s_h + B_j a_h + c_j)`` and
  ``b_{h+1} = b_h T(s_{h+1})`` (T: the transition matrix at the rollout state).  Exact for
  one step; over longer horizons it evaluates the transitions at the mean state (a moment
  approximation, the one the MPC plans with); exact for every horizon when the transitions
  do not depend on the state and A = I (b_only ARHMM).  With nonlinear features (a
  distance, an abs, a projection) the features too are those of the mean state,
  phi(E[s]), not E[phi(s)] (a distance of the mean is at most the mean distance): the
  samples are the forecast to use where that difference matters.
* ``samples``: draws from the model's predictive distribution itself: rho_t from the
  filtered prior, ``s_{h+1} ~ N(A s_h + B a_h + c, Sigma)`` in the drawn phase, then
  ``rho_{h+1} ~ T(s_{h+1})[rho_h]``; the features are evaluated at every sampled state.

:class:`OneStepPredictor` holds the one-step prediction (every phase's mean from one product
with ``[s, a, 1]``; the transition matrices at a batch of states) and the vectorized mixture
rollout; ``star_ros.control``'s ``ModelRollout`` extends it, so forecasts and the MPC's plans
are the same numbers.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = ['Forecast', 'OneStepPredictor', 'filtered_phase_prior', 'filtered_phase_priors', 'softmax_last',
           'forecast', 'forecast_every_step']


def softmax_last(z: np.ndarray) -> np.ndarray:
    """Softmax over the last (short: K) axis, in place.  Column by column: numpy's
    reductions over a length-3 axis cost twice the whole exp."""
    K = z.shape[-1]
    top = z[..., 0].copy()
    for j in range(1, K):
        np.maximum(top, z[..., j], out=top)
    z -= top[..., None]
    np.exp(z, out=z)
    total = z[..., 0].copy()
    for j in range(1, K):
        total += z[..., j]
    z /= total[..., None]
    return z


class OneStepPredictor:
    """One-step prediction and the vectorized mixture rollout of one model's parameters."""

    def __init__(self, params):
        self.params = params
        self.K, self.n, self.m = params.n_phases, params.n_state, params.n_action
        self.star = params.kind == 'star'
        K, n, m = self.K, self.n, self.m
        # [A_j B_j c_j] stacked: all phases' means from one product with [s, a, 1]
        G = np.concatenate([params.A, params.B, params.c[:, :, None]], axis=2)  # (K, n, n+m+1)
        self.G = G
        self.Gflat_T = G.reshape(K * n, n + m + 1).T.copy()
        self.P = None
        if self.star:
            # linear features: standardization folded into one product; else featuremap
            self.fM, self.fo = (params.std_feature_map() if params.feature_ops is None
                                else (None, None))
            self.W = params.W                                   # (K, K, d)
            self.Wflat_T = params.W.reshape(K * K, -1).T.copy()  # (d, K*K)
        elif params.P is not None:
            self.P = params.P

    def transition_matrices(self, S: np.ndarray) -> np.ndarray:
        """(N, K, K) p(rho_{t+1} = j | rho_t = i, s_{t+1} = S[n]) (ARHMM: P for every n)."""
        N = S.shape[0]
        if self.star:
            phi = self.std_features(S)
            return softmax_last((phi @ self.Wflat_T).reshape(N, self.K, self.K))
        if self.P is not None:
            return np.broadcast_to(self.P, (N, self.K, self.K))
        p = self.params               # any other registered transitions component
        T = p.transitions.probs(p.component_arrays, p.std_features(S))
        return np.broadcast_to(T, (N, self.K, self.K)) if T.ndim == 2 else T

    def std_features(self, S: np.ndarray) -> np.ndarray:
        """(N, d) standardized features phi~ of states S (N, n) (STAR parameters)."""
        if self.fM is not None:
            return S @ self.fM + self.fo
        return self.params.std_features(S)

    def _design(self, S, a):
        return np.concatenate([S, a, np.ones((S.shape[0], 1))], axis=1)

    def phase_means(self, S: np.ndarray, a: np.ndarray) -> np.ndarray:
        """(N, K, n): every phase's mean of s' from states S (N, n) under actions a (N, m)."""
        return (self._design(S, a) @ self.Gflat_T).reshape(S.shape[0], self.K, self.n)

    def mixture(self, s0, b0, actions):
        """states (N, H+1, n) (``[:, 0] = s0``), phase probabilities (N, H, K) of the
        mixture rollout from ``s0`` with phase prior ``b0`` under ``actions`` (N, H, m)."""
        actions = np.asarray(actions, dtype=float)
        N, H, _ = actions.shape
        K, n = self.K, self.n
        states = np.empty((N, H + 1, n))
        phases = np.empty((N, H, K))
        S = np.broadcast_to(np.asarray(s0, dtype=float), (N, n))
        b = np.broadcast_to(np.asarray(b0, dtype=float), (N, K))
        states[:, 0] = S
        for t in range(H):
            mu = (self._design(S, actions[:, t]) @ self.Gflat_T).reshape(N, K, n)
            phases[:, t] = b
            S = np.einsum('nk,nki->ni', b, mu)
            states[:, t + 1] = S
            if t + 1 < H:
                if self.P is not None:
                    b = b @ self.P
                else:
                    b = np.einsum('ni,nij->nj', b, self.transition_matrices(S))
        return states, phases


@dataclass(frozen=True)
class Forecast:
    """What :func:`forecast` predicts for s_{t+1}..s_{t+H}.

    ``mean`` (H, n): the mixture rollout; ``phase_probs`` (H, K): p(rho_{t+h}) of the
    mixture rollout (row 0 is the filtered prior, exact); ``samples`` (S, H, n) and
    ``sample_phases`` (S, H): draws from the model, or None when ``n_samples`` = 0.
    """

    mean: np.ndarray
    phase_probs: np.ndarray
    samples: Optional[np.ndarray] = None
    sample_phases: Optional[np.ndarray] = None

    @property
    def prior(self) -> np.ndarray:
        """(K,) p(rho_t | s_0..s_t, a_0..a_{t-1}): the phase of the first forecast step."""
        return self.phase_probs[0]


def _checked(name: str, x, shape_tail: tuple, ndim: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1 and ndim == 2 and shape_tail == (1,):
        x = x[:, None]
    if x.ndim != ndim or x.shape[1:] != shape_tail:
        raise ValueError(f'forecast: {name} must have shape (*, {", ".join(map(str, shape_tail))})'
                         f', got {x.shape}')
    if not np.all(np.isfinite(x)):
        raise ValueError(f'forecast: {name} contain NaN or inf')
    return x


def filtered_phase_prior(model, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(K,) p(rho_t | s_0..s_t, a_0..a_{t-1}) of a prefix of t transitions (t may be 0)."""
    from .inference import initial_log_probs, transition_probs
    p = model.check_fitted()
    if actions.shape[0] == 0:
        prior = np.exp(initial_log_probs(p, states[:1]))[0]
    else:
        alpha = np.asarray(model.filter((states, actions)))[-1]     # p(rho_{t-1} | s_0..s_t)
        T = transition_probs(p, states[-1:])
        prior = alpha @ (T[0] if T.ndim == 3 else T)
    return prior / prior.sum()


def forecast(model, states, actions, future_actions, n_samples: int = 0,
             rng=None) -> Forecast:
    """Predict s_{t+1}..s_{t+H} from a prefix s_0..s_t (``states`` (t+1, n)), a_0..a_{t-1}
    (``actions`` (t, m)) under ``future_actions`` a_t..a_{t+H-1} (H, m).

    ``model``: a fitted :class:`~star_ros.model.StarModel`.  ``n_samples`` > 0 adds that
    many sampled futures (``rng``: seed or Generator).  See the module docstring for what
    ``mean`` and ``samples`` are.
    """
    from .inference import sample_trajectories
    p = model.check_fitted()
    n, m = p.n_state, p.n_action
    states = _checked('states', states, (n,), 2)
    actions = _checked('actions', np.asarray(actions, dtype=float).reshape(-1, m), (m,), 2)
    future = _checked('future_actions',
                      np.asarray(future_actions, dtype=float).reshape(-1, m), (m,), 2)
    if states.shape[0] != actions.shape[0] + 1:
        raise ValueError(f'forecast: {states.shape[0]} states need {states.shape[0] - 1} '
                         f'actions, got {actions.shape[0]}')
    if future.shape[0] == 0:
        raise ValueError('forecast: future_actions is empty (horizon 0)')
    prior = filtered_phase_prior(model, states, actions)
    roll, phases = OneStepPredictor(p).mixture(states[-1], prior, future[None])
    samples = sample_phases = None
    if n_samples > 0:
        drawn, sample_phases = sample_trajectories(p, states[-1], future, int(n_samples), rng,
                                                   phase_prior=prior)
        samples = drawn[:, 1:]
    return Forecast(roll[0, 1:], phases[0], samples, sample_phases)


def filtered_phase_priors(model, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(T, K): row t is p(rho_t | s_0..s_t, a_0..a_{t-1}) of an episode of T transitions
    (:func:`filtered_phase_prior` of every prefix, from one filter pass)."""
    from .inference import initial_log_probs, transition_probs
    p = model.check_fitted()
    T = actions.shape[0]
    out = np.empty((T, p.n_phases))
    out[0] = np.exp(initial_log_probs(p, states[:1]))[0]
    if T > 1:
        alpha = np.asarray(model.filter((states, actions)))            # (T, K)
        P = transition_probs(p, states[1:T])
        out[1:] = np.einsum('ti,tij->tj', alpha[:T - 1], P) if P.ndim == 3 else alpha[:T - 1] @ P
    return out / out.sum(1, keepdims=True)


def forecast_every_step(model, states, actions, horizon: int):
    """Mixture forecasts of ``horizon`` steps from every step t with t + horizon <= T of one
    episode: (starts (N,), means (N, horizon, n)), the same numbers as
    ``forecast(states[:t+1], actions[:t], actions[t:t+horizon]).mean`` for each start t."""
    states, actions = np.asarray(states, dtype=float), np.asarray(actions, dtype=float)
    T = actions.shape[0]
    starts = np.arange(0, T - horizon + 1)
    if starts.size == 0:
        return starts, np.empty((0, horizon, states.shape[1]))
    priors = filtered_phase_priors(model, states, actions)[starts]
    windows = np.stack([actions[t:t + horizon] for t in starts])
    roll, _ = OneStepPredictor(model.check_fitted()).mixture(states[starts], priors, windows)
    return starts, roll[:, 1:]
