"""Initial-phase models: p(rho_0 = j | s_0) = softmax_j(W0[j] . phi~(s_0)) (STAR) or pi_j."""
from __future__ import annotations

import numpy as np

from ..numerics import log_softmax, softmax
from ..parallel import sum_rows
from .base import InitialModel, register_initial
from .softmax_regression import fit_softmax_regression

__all__ = ['SoftmaxInitial', 'VectorInitial']


@register_initial
class SoftmaxInitial(InitialModel):
    """State-dependent initial phase; M-step: weighted softmax regression on phi~(s_0)."""
    name = 'softmax'

    @staticmethod
    def shapes(K, d):
        return {'W0': (K, d)}

    def default_arrays(self, K, d):
        return {'W0': np.zeros((K, d))}

    @staticmethod
    def validate(arrays):
        pass

    @staticmethod
    def log_probs(arrays, phi0):
        return log_softmax(phi0 @ arrays['W0'].T)

    @staticmethod
    def probs(arrays, phi0):
        return softmax(phi0 @ arrays['W0'].T)

    @staticmethod
    def regression_targets(gamma0):
        return [('W0', None, np.ascontiguousarray(gamma0))]

    def m_step(self, arrays, phi0, gamma0):
        return {'W0': fit_softmax_regression(phi0, gamma0, arrays['W0'], self.l2)}

    def log_prior(self, arrays):
        return -0.5 * self.l2 * float(np.sum(arrays['W0'] ** 2))

    @staticmethod
    def permute(arrays, perm):
        return {'W0': np.ascontiguousarray(arrays['W0'][perm])}

    @staticmethod
    def n_free(K, d):
        return (K - 1) * d


@register_initial
class VectorInitial(InitialModel):
    """State-independent initial phase; M-step: normalized counts + pseudo-count (Dirichlet)."""
    name = 'vector'

    @staticmethod
    def shapes(K, d):
        return {'pi': (K,)}

    def default_arrays(self, K, d):
        return {'pi': np.full(K, 1.0 / K)}

    @staticmethod
    def validate(arrays):
        pi = arrays['pi']
        if np.any(pi < 0) or abs(pi.sum() - 1) > 1e-8:
            raise ValueError('pi must be a probability vector')

    @staticmethod
    def log_probs(arrays, phi0):
        with np.errstate(divide='ignore'):
            return np.broadcast_to(np.log(arrays['pi']), (phi0.shape[0], arrays['pi'].size)).copy()

    @staticmethod
    def probs(arrays, phi0):
        return np.broadcast_to(arrays['pi'], (phi0.shape[0], arrays['pi'].size)).copy()

    @staticmethod
    def count_statistic(gamma0):
        return sum_rows(gamma0)

    def m_step_from_counts(self, arrays, counts):
        cnt = counts + self.pseudocount
        return {'pi': cnt / cnt.sum()}

    def m_step(self, arrays, phi0, gamma0):
        return self.m_step_from_counts(arrays, self.count_statistic(gamma0))

    def log_prior(self, arrays):
        if self.pseudocount == 0:
            return 0.0
        return self.pseudocount * float(np.sum(np.log(arrays['pi'])))

    @staticmethod
    def permute(arrays, perm):
        return {'pi': np.ascontiguousarray(arrays['pi'][perm])}

    @staticmethod
    def n_free(K, d):
        return K - 1
