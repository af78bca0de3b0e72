"""Transition models p(rho_t = j | rho_{t-1} = i, s_t).

- ``star``       per source phase a softmax of the features: softmax_j(W[i, j] . phi~(s_t))
- ``arhmm``      a stationary row-stochastic matrix P_ij
- ``recurrent``  destination-only (ssm's "recurrent only"): softmax_j(R[j] . phi~(s_t)),
                 the same for every source phase -- added as one class in this file.
"""
from __future__ import annotations

import math

import numpy as np

from ..numerics import log_softmax, softmax
from ..parallel import sum_rows
from .base import Transitions, register_transitions, sticky_point
from .softmax_regression import fit_softmax_regression, shared_products

__all__ = ['StarTransitions', 'StationaryTransitions', 'RecurrentTransitions']


def _sticky_logit(K: int) -> float:
    """Logit of staying that gives p(stay) = 0.9 against K-1 equally likely others."""
    return math.log(9.0 * (K - 1)) if K > 1 else 0.0


@register_transitions
class StarTransitions(Transitions):
    """STAR: one weighted softmax regression per source phase in the M-step."""
    name = 'star'
    initial = 'softmax'

    @staticmethod
    def shapes(K, d):
        return {'W': (K, K, d)}

    def default_arrays(self, K, d, bias_index=None, bias_value=1.0):
        W = np.zeros((K, K, d))
        if bias_index is not None and K > 1:
            W[np.arange(K), np.arange(K), bias_index] = _sticky_logit(K) / bias_value
        return {'W': W}

    @staticmethod
    def validate(arrays):
        pass

    @staticmethod
    def logit_weights(arrays):
        return arrays['W']

    @staticmethod
    def log_probs(arrays, phi):
        K = arrays['W'].shape[0]
        return log_softmax((phi @ arrays['W'].reshape(K * K, -1).T).reshape(-1, K, K))

    @staticmethod
    def probs(arrays, phi):
        K = arrays['W'].shape[0]
        return softmax((phi @ arrays['W'].reshape(K * K, -1).T).reshape(-1, K, K))

    @staticmethod
    def regression_targets(xi):
        """The M-step's softmax regressions: (array name, index, targets) -- one per source
        phase i, targets xi[:, i, :] (contiguous: xi is a view of a source-major array)."""
        return [('W', i, xi[:, i, :]) for i in range(xi.shape[1])]

    def m_step(self, arrays, phi, xi, phi2=None):
        """``phi`` (N-S, d) features of s_t for t >= 1, ``xi`` (N-S, K, K) pair marginals;
        ``phi2`` optionally their :func:`feature_products` (constant over EM iterations)."""
        W = np.empty_like(arrays['W'])
        targets = self.regression_targets(xi)
        if self.sticky > 0:
            # the sticky prior: `sticky` pseudo-observations of staying at the mean state's
            # features, one extra row in each source phase's regression (exactly the prior's
            # term of the objective, see sticky_log_prior)
            K = xi.shape[1]
            phi = np.vstack([phi, sticky_point(phi)[None]])
            phi2 = None
            targets = [(name, i, np.vstack([L, self.sticky * np.eye(K)[i][None]]))
                       for name, i, L in targets]
        phi2 = shared_products(phi, phi2)      # shared by the K regressions' Hessians
        for name, i, L in targets:
            W[i] = fit_softmax_regression(phi, L, arrays[name][i], self.l2, self.maxiter,
                                          Phi2=phi2)
        return {'W': W}

    def log_prior(self, arrays):
        return -0.5 * self.l2 * float(np.sum(arrays['W'] ** 2))

    @staticmethod
    def permute(arrays, perm):
        return {'W': np.ascontiguousarray(arrays['W'][perm][:, perm])}

    @staticmethod
    def n_free(K, d):
        return K * (K - 1) * d


@register_transitions
class StationaryTransitions(Transitions):
    """ARHMM: expected transition counts + pseudo-count (Dirichlet MAP) in the M-step."""
    name = 'arhmm'
    initial = 'vector'
    state_dependent = False

    @staticmethod
    def shapes(K, d):
        return {'P': (K, K)}

    def default_arrays(self, K, d, bias_index=None, bias_value=1.0):
        P = np.full((K, K), 0.1 / max(K - 1, 1)) if K > 1 else np.ones((1, 1))
        np.fill_diagonal(P, 0.9 if K > 1 else 1.0)
        return {'P': P}

    @staticmethod
    def validate(arrays):
        P = arrays['P']
        if np.any(P < 0) or np.any(np.abs(P.sum(1) - 1) > 1e-8):
            raise ValueError('P must be row-stochastic')

    @staticmethod
    def log_probs(arrays, phi):
        with np.errstate(divide='ignore'):
            return np.log(arrays['P'])

    @staticmethod
    def probs(arrays, phi):
        return arrays['P']

    @staticmethod
    def count_statistic(xi):
        """The M-step's sufficient statistic: expected transition counts (sums add up)."""
        return sum_rows(xi)

    def m_step_from_counts(self, arrays, counts):
        cnt = counts + self.pseudocount + self.sticky * np.eye(counts.shape[0])
        return {'P': cnt / cnt.sum(1, keepdims=True)}

    def m_step(self, arrays, phi, xi, phi2=None):
        return self.m_step_from_counts(arrays, self.count_statistic(xi))

    def log_prior(self, arrays):
        if self.pseudocount == 0:
            return 0.0
        return self.pseudocount * float(np.sum(np.log(arrays['P'])))

    @staticmethod
    def permute(arrays, perm):
        return {'P': np.ascontiguousarray(arrays['P'][perm][:, perm])}

    @staticmethod
    def n_free(K, d):
        return K * (K - 1)


@register_transitions
class RecurrentTransitions(Transitions):
    """Destination-only state-dependent transitions: p(rho_t = j | s_t) = softmax_j(R[j] . phi~).

    The phase of the previous step does not matter, so the M-step is one softmax regression
    on the destination marginals sum_i xi_t(i, j) -- exact, since the expected log-likelihood
    sum_ij xi_ij log p_j(s_t) only sees those sums.
    """
    name = 'recurrent'
    initial = 'softmax'

    @staticmethod
    def shapes(K, d):
        return {'R': (K, d)}

    def default_arrays(self, K, d, bias_index=None, bias_value=1.0):
        return {'R': np.zeros((K, d))}

    @staticmethod
    def validate(arrays):
        pass

    @staticmethod
    def logit_weights(arrays):
        R = arrays['R']
        return np.ascontiguousarray(np.broadcast_to(R[None], (R.shape[0],) + R.shape))

    @staticmethod
    def log_probs(arrays, phi):
        K = arrays['R'].shape[0]
        lp = log_softmax(phi @ arrays['R'].T)
        return np.broadcast_to(lp[:, None, :], (phi.shape[0], K, K))

    @staticmethod
    def probs(arrays, phi):
        K = arrays['R'].shape[0]
        p = softmax(phi @ arrays['R'].T)
        return np.ascontiguousarray(np.broadcast_to(p[:, None, :], (phi.shape[0], K, K)))

    @staticmethod
    def regression_targets(xi):
        return [('R', None, np.ascontiguousarray(xi.sum(1)))]

    def m_step(self, arrays, phi, xi, phi2=None):
        if self.sticky > 0:
            raise ValueError('sticky is not defined for recurrent transitions (no source phase)')
        (name, _, dest), = self.regression_targets(xi)
        return {'R': fit_softmax_regression(phi, dest, arrays[name], self.l2, self.maxiter,
                                            Phi2=phi2)}

    def log_prior(self, arrays):
        return -0.5 * self.l2 * float(np.sum(arrays['R'] ** 2))

    @staticmethod
    def permute(arrays, perm):
        return {'R': np.ascontiguousarray(arrays['R'][perm])}

    @staticmethod
    def n_free(K, d):
        return (K - 1) * d
