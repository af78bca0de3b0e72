"""Rolling a fitted STAR/ARHMM model forward under candidate action sequences (vectorized).

From the current state ``s_k`` and the filter's phase prior ``p(rho_k | s_0..s_k, a_..)`` the
model's phase mixture is propagated over H steps for N action sequences at once:

* ``mixture`` (default): one mean state and one phase distribution per sequence;
  ``s_{t+1} = sum_j b_t[j] (A_j s_t + B_j a_t + c_j)`` and ``b_{t+1} = b_t T(s_{t+1})``, where
  ``T(s)`` is STAR's state-dependent transition matrix at the rollout state (softmax of
  ``W[i, j] . phi~(s)``) and the ARHMM's stationary ``P``; nonlinear features (distances,
  abs, projections) are evaluated at that mean state, phi(E[s]);
* ``sampled``: one phase path per sample, ``rho_{t+1} ~ T(s_{t+1})[rho_t]``, and the state
  follows that phase's mean dynamics (the planner draws several particles per sequence).

Only the model's public parameters (``StarParams``: A, B, c, W, P, the feature map) are used.
"""
from __future__ import annotations

import numpy as np

from star_ros.model.forecast import OneStepPredictor, softmax_last as _softmax_last

__all__ = ['ModelRollout', 'rollout_naive']


class ModelRollout(OneStepPredictor):
    """Vectorized rollouts of one model's parameters: the mixture rollout and the one-step
    prediction are :class:`~star_ros.model.forecast.OneStepPredictor`'s (the library's
    forecast runs the same code); sampled phase paths are added here."""

    def sampled(self, s0, b0, actions, rng: np.random.Generator):
        """One phase path per row: states (N, H+1, n), one-hot phases (N, H, K)."""
        actions = np.asarray(actions, dtype=float)
        N, H, _ = actions.shape
        K, n = self.K, self.n
        states = np.empty((N, H + 1, n))
        phases = np.zeros((N, H, K))
        S = np.broadcast_to(np.asarray(s0, dtype=float), (N, n)).copy()
        states[:, 0] = S
        rows = np.arange(N)
        r = _draw(np.broadcast_to(np.asarray(b0, dtype=float), (N, K)), rng)
        for t in range(H):
            phases[rows, t, r] = 1.0
            X = self._design(S, actions[:, t])
            S = np.einsum('nij,nj->ni', self.G[r], X)
            states[:, t + 1] = S
            if t + 1 < H:
                if self.star:
                    phi = self.std_features(S)
                    probs = _softmax_last(np.einsum('nd,njd->nj', phi, self.W[r]))
                else:
                    probs = self.P[r]
                r = _draw(probs, rng)
        return states, phases


def _draw(probs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One categorical draw per row of ``probs`` (N, K)."""
    c = np.cumsum(probs, axis=1)
    u = rng.random((probs.shape[0], 1)) * c[:, -1:]
    return np.minimum((u > c).sum(axis=1), probs.shape[1] - 1)


def rollout_naive(params, s0, b0, actions):
    """The mixture rollout one sequence and one phase at a time (the benchmark's baseline and
    the tests' reference): same result as :meth:`ModelRollout.mixture`."""
    actions = np.asarray(actions, dtype=float)
    N, H, _ = actions.shape
    K = params.n_phases
    linear = params.kind == 'star' and params.feature_ops is None
    M, o = params.std_feature_map() if linear else (None, None)
    states = np.empty((N, H + 1, params.n_state))
    phases = np.empty((N, H, K))
    for i in range(N):
        s = np.asarray(s0, dtype=float).copy()
        b = np.asarray(b0, dtype=float).copy()
        states[i, 0] = s
        for t in range(H):
            a = actions[i, t]
            phases[i, t] = b
            s = sum(b[j] * (params.A[j] @ s + params.B[j] @ a + params.c[j]) for j in range(K))
            states[i, t + 1] = s
            if params.kind == 'star':
                phi = s @ M + o if linear else params.std_features(s[None])[0]
                T = np.empty((K, K))
                for j in range(K):
                    z = params.W[j] @ phi
                    z = np.exp(z - z.max())
                    T[j] = z / z.sum()
            else:
                T = params.P
            b = b @ T
    return states, phases
