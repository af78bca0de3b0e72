"""Online phase filter: one update per model step, for the live estimator.

``OnlineFilter(params)`` does all the precomputation once (one matrix maps x = [s, a, 1] to
everything a step needs) and owns it; it keeps no reference to anything a caller might
change.  Use it statefully (``f.step(s, a)``; ``f.reset()`` at an episode start) or
functionally (``f.update(state, s, a)`` with the immutable :class:`FilterState` of the last
result).  For k >= 1 the posterior over rho_{k-1} equals row k-1 of the offline filter.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from .numerics import cholesky_whitening

__all__ = ['OnlineFilter', 'FilterState', 'FilterResult']

_ndarray = np.ndarray
_new_tuple = tuple.__new__
_F8 = np.dtype(float)


class FilterState(NamedTuple):
    """Filter state after ``step`` messages (immutable; arrays are the filter's own copies)."""
    step: int                       # number of messages consumed so far
    prior: Optional[np.ndarray]     # (K,) p(rho_{step-1} | s_0..s_{step-1}, a_0..a_{step-2})
    whitened: Optional[np.ndarray]  # (K*n,) L_k^{-1} (predicted mean of s_step), internal
    filter: 'OnlineFilter'          # the filter that made it


class FilterResult:
    """Result of one filter update (read-only attributes).

    ``state``               the FilterState to pass to the next update
    ``phase_posterior``     (K,) p(rho_{k-1} | s_0..s_k, a_0..a_{k-1}); None at k = 0
    ``phase_prior``         (K,) p(rho_k | s_0..s_k, a_0..a_{k-1}): the phase of the next transition
    ``predicted_mean``      (n,) E[s_{k+1} | s_0..s_k, a_0..a_k] (phase mixture)
    ``predicted_cov``       (n, n) Cov[s_{k+1} | ...] of the mixture (computed on first access)
    ``switch_probability``  p(rho_k != rho_{k-1} | s_0..s_k, a_0..a_{k-1}); 0 at k = 0
    ``log_likelihood``      log p(s_k | s_0..s_{k-1}, a_0..a_{k-1}); 0 at k = 0
    """

    __slots__ = ('state', 'phase_posterior', 'phase_prior', 'predicted_mean',
                 'switch_probability', 'log_likelihood', '_mus', '_cov')

    def __init__(self, state, phase_posterior, phase_prior, predicted_mean, switch_probability,
                 log_likelihood, mus=None):
        self.state = state
        self.phase_posterior = phase_posterior
        self.phase_prior = phase_prior
        self.predicted_mean = predicted_mean
        self.switch_probability = switch_probability
        self.log_likelihood = log_likelihood
        self._mus = mus
        self._cov = None

    @property
    def predicted_cov(self) -> np.ndarray:
        if self._cov is None:
            f = self.state.filter
            w, mus = self.phase_prior, self._mus
            dm = mus - self.predicted_mean
            cov = (w @ f.sigma_rows).reshape(f.n, f.n)
            cov += (dm.T * w) @ dm
            self._cov = cov
        return self._cov

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in (
            'state', 'phase_posterior', 'phase_prior', 'predicted_mean', 'predicted_cov',
            'switch_probability', 'log_likelihood')}

    def __repr__(self) -> str:
        return (f'FilterResult(step={self.state.step}, phase_posterior={self.phase_posterior}, '
                f'switch_probability={self.switch_probability:.4g}, '
                f'log_likelihood={self.log_likelihood:.6g})')


class OnlineFilter:
    """Precomputed one-step phase filter of ``params`` (any registered transitions).

    The matrix ``big`` maps x = [s, a, 1] to: rows [0, Kn) predicted means G_k x;
    [Kn, 2Kn) their whitened versions L_k^{-1} G_k x (kept for the next step); [2Kn, 3Kn)
    L_k^{-1} s (the whitened current state); state-dependent transitions only: [3Kn, 3Kn+K^2)
    transition logits and [3Kn+K^2, 3Kn+K^2+K) initial logits -- or, for nonlinear features,
    [3Kn, 3Kn+p) the features' linear pre-map, from which the kernel computes the features
    and the logits (``onlinekernel.online_step_features``).
    """

    def __init__(self, params):
        K, n, m = params.n_phases, params.n_state, params.n_action
        self.params = params
        self.K, self.n, self.m = K, n, m
        p = n + m + 1
        G = params.dynamics_matrix()                            # (K, n, p)
        Linv, logc = cholesky_whitening(params.Sigma)
        Q = np.einsum('kij,kjp->kip', Linv, G)
        Hx = np.zeros((K * n, p))
        Hx[:, :n] = Linv.reshape(K * n, n)
        blocks = [G.reshape(K * n, p), Q.reshape(K * n, p), Hx]
        comp = params.component_arrays
        W = params.transitions.logit_weights(comp)
        self.state_dependent = W is not None
        self._features = None      # nonlinear features: the kernel's extra arguments
        if self.state_dependent and params.feature_ops is not None:
            blocks.append(self._premap_rows(params, p))
            self._features = (params.feature_ops, params.feature_mean.copy(),
                              params.feature_scale.copy(),
                              np.ascontiguousarray(np.vstack([W.reshape(K * K, -1), comp['W0']])))
            self.P = self.pi = None
        elif self.state_dependent:
            M, o = params.std_feature_map()                      # phi~ = s @ M + o
            W0 = comp['W0']
            for Wr in (W.reshape(K * K, -1), W0):
                Bk = np.zeros((Wr.shape[0], p))
                Bk[:, :n] = Wr @ M.T
                Bk[:, -1] = Wr @ o
                blocks.append(Bk)
            self.P = self.pi = None
        else:
            self.P = np.array(comp['P'])
            self.pi = np.array(comp['pi'])
        self.big = np.ascontiguousarray(np.vstack(blocks))
        self.logc_max = float(logc.max())
        self.logc = logc - self.logc_max                        # <= 0: exp never overflows
        self.sigma_rows = params.Sigma.reshape(K, n * n).copy()
        self._s_shape, self._a_shape = (n,), (m,)
        from .onlinekernel import online_step, online_step_features, row_layout   # numba
        self._kernel = online_step if self._features is None else online_step_features
        self._layout = row_layout(K, n)
        self._stationary = (np.zeros((0, K)) if self.state_dependent
                            else np.ascontiguousarray(np.vstack([self.P, self.pi])))
        extra = 0 if self._features is None else self._features[0].shape[0] + K * K + K
        self._work = np.empty(self.big.shape[0] + 2 * K + extra)
        self._no_prior = np.ones(K) / K
        self._no_whitened = np.zeros(K * n)
        self._new_block()
        self._state = self.initial_state()

    @staticmethod
    def _premap_rows(params, p: int) -> np.ndarray:
        """(p_z, n+m+1) rows mapping x = [s, a, 1] to the features' pre-map z."""
        n, pz = params.n_state, params.feature_matrix.shape[1]
        rows = np.zeros((pz, p))
        rows[:, :n] = params.feature_matrix.T
        rows[:, -1] = params.feature_offset
        return rows

    #: steps per output block: the outputs of a step are views of one row of it, so a step
    #: allocates nothing; a block is allocated every this many steps (rows are never reused:
    #: results and states handed out stay valid)
    BLOCK_STEPS = 256

    def _new_block(self) -> None:
        K, n = self.K, self.n
        width = self._layout['mus'][1]
        block = np.empty((self.BLOCK_STEPS, width))
        cols = {k: block[:, a:b] for k, (a, b) in self._layout.items()}
        self._block, self._row = block, 0
        self._views = (cols['posterior'], cols['prior'], cols['whitened'], cols['mean'],
                       cols['mus'].reshape(self.BLOCK_STEPS, K, n))

    # ------------------------------------------------------------------ stateful use
    def reset(self) -> None:
        """Start a new episode."""
        self._state = self.initial_state()

    def step(self, s_k, a_k) -> FilterResult:
        """Consume model step k (state ``s_k`` and the action ``a_k`` applied in it)."""
        res = self.update(self._state, s_k, a_k)
        self._state = res.state
        return res

    @property
    def state(self) -> FilterState:
        return self._state

    # ------------------------------------------------------------------ functional use
    def initial_state(self) -> FilterState:
        return FilterState(0, None, None, self)

    def update(self, fs: FilterState, s_k, a_k) -> FilterResult:
        """The result of consuming step k after state ``fs``.  Raises ValueError on a wrong
        shape or a non-finite state/action (``fs`` is unchanged)."""
        s, a = s_k, a_k
        # float64 arrays (the assembler's) as they are: two numpy calls fewer per step
        if s.__class__ is not _ndarray or s.dtype is not _F8:
            s = np.asarray(s_k, dtype=float)
        if a.__class__ is not _ndarray or a.dtype is not _F8:
            a = np.asarray(a_k, dtype=float)
        if s.shape != self._s_shape or a.shape != self._a_shape:
            raise ValueError(f'filter_step: state must have shape ({self.n},) and action '
                             f'({self.m},), got {s.shape} and {a.shape}')
        row = self._row
        if row == self.BLOCK_STEPS:
            self._new_block()
            row = 0
        step = fs.step
        if self._features is None:
            ok, switch, ll = self._kernel(
                self.big, s, a, fs.prior if step else self._no_prior,
                fs.whitened if step else self._no_whitened, self.logc, self._stationary,
                self._work, self._block, row, step)
        else:
            ok, switch, ll = self._kernel(
                self.big, s, a, fs.prior if step else self._no_prior,
                fs.whitened if step else self._no_whitened, self.logc, self._stationary,
                self._work, self._block, row, step, *self._features)
        if not ok:
            raise ValueError(f'filter_step: non-finite state or action at step {step}')
        self._row = row + 1
        post, prior, wq, mean, mus = self._views
        prior = prior[row]
        # tuple.__new__ is FilterState(...) without the namedtuple's Python-level __new__
        return FilterResult(_new_tuple(FilterState, (step + 1, prior, wq[row], self)),
                            post[row] if step else None,
                            prior, mean[row], switch, ll + self.logc_max if step else 0.0,
                            mus[row])
