"""The compiled (numba) online filter update: one call per model step, no allocation.

``online_step`` reads the step's state and action as they come, checks them, and writes
every output of the step into one row of the filter's output block (``online.OnlineFilter``
hands out views of that row), so a step allocates nothing and boxes nothing but two floats
and a flag.  Row layout, for K phases and n state dimensions (:func:`row_layout`):

    [0, K)            posterior over rho_{k-1} (unset at step 0)
    [K, 2K)           prior of the next phase rho_k
    [2K, 2K+Kn)       whitened predicted means L_k^{-1} G_k x (what the next step needs)
    [2K+Kn, 2K+Kn+n)  predicted mean (phase mixture)
    [2K+Kn+n, ...)    per-phase predicted means (K, n) row-major

Log-space throughout: an outlier state or an underflowing transition row needs no fallback.
The arithmetic is that of the filter's reference recursion, in the same order.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ['online_step', 'online_step_features', 'feature_row', 'row_layout']

#: featuremap.ZERO_DIRECTION (a literal: this module's compiled cache must not depend on
#: another module's source; test_nonlinear_features checks the two agree)
ZERO_DIRECTION = 1e-9


def row_layout(K: int, n: int) -> dict:
    """{name: (start, stop)} of the outputs in a row (see the module docstring)."""
    Kn = K * n
    return {'posterior': (0, K), 'prior': (K, 2 * K), 'whitened': (2 * K, 2 * K + Kn),
            'mean': (2 * K + Kn, 2 * K + Kn + n), 'mus': (2 * K + Kn + n, 2 * K + 2 * Kn + n)}


@njit(cache=True, nogil=True)
def online_step(big, s, a, prior, whitened, logc, stationary, work, block, row, step):
    """One update into ``block[row]``.  ``big`` (R, n+m+1) the filter's matrix, ``s`` (n,),
    ``a`` (m,), ``prior`` (K,) and ``whitened`` (K*n,) of the previous step, ``logc`` (K,),
    ``stationary`` (K+1, K) = [P; pi] of stationary transitions or (0, K) for
    state-dependent ones, ``work`` (R + 2K,) scratch.  Returns (ok: the inputs are finite,
    switch probability, log-likelihood)."""
    if not _finite(s, a):
        return False, 0.0, 0.0
    R = big.shape[0]
    out = work[:R]
    _affine(big, s, a, out)
    K, n = logc.shape[0], s.shape[0]
    # linear features: the logits are rows of ``big`` (standardization and W folded in)
    switch, ll = _finish(out, out, 3 * K * n, prior, whitened, logc, stationary, work[R:],
                         block[row], step, K, n)
    return True, switch, ll


@njit(cache=True, nogil=True)
def online_step_features(big, s, a, prior, whitened, logc, stationary, work, block, row,
                         step, ops, feature_mean, feature_scale, logit_weights):
    """:func:`online_step` for nonlinear features.  Rows [3Kn, 3Kn+p) of ``big`` are the
    features' linear pre-map z; ``ops`` (d, 4) the operations (``featuremap``),
    ``feature_mean``/``feature_scale`` (d,) the standardization, ``logit_weights``
    (K*K+K, d) the transition then initial weights; ``work`` (R + 2K + d + K*K + K,)."""
    if not _finite(s, a):
        return False, 0.0, 0.0
    R = big.shape[0]
    out = work[:R]
    _affine(big, s, a, out)
    K, n, d = logc.shape[0], s.shape[0], ops.shape[0]
    phi = work[R + 2 * K:R + 2 * K + d]
    logits = work[R + 2 * K + d:]
    feature_row(out[3 * K * n:], ops, phi)
    for j in range(d):
        phi[j] = (phi[j] - feature_mean[j]) / feature_scale[j]
    for q in range(logit_weights.shape[0]):
        acc = 0.0
        for j in range(d):
            acc += logit_weights[q, j] * phi[j]
        logits[q] = acc
    switch, ll = _finish(out, logits, 0, prior, whitened, logc, stationary, work[R:],
                         block[row], step, K, n)
    return True, switch, ll


@njit(nogil=True)
def feature_row(z, ops, phi):
    """phi (d,) <- the features of one pre-mapped state z (p,): the scalar form of
    ``featuremap.evaluate`` (same operations, same zero-direction rule)."""
    for j in range(ops.shape[0]):
        code, start, length, other = ops[j, 0], ops[j, 1], ops[j, 2], ops[j, 3]
        if code == 0:                                   # OP_LINEAR
            phi[j] = z[start]
        elif code == 1:                                 # OP_ABS
            phi[j] = abs(z[start])
        elif code == 2:                                 # OP_NORM
            acc = 0.0
            for i in range(length):
                acc += z[start + i] * z[start + i]
            phi[j] = np.sqrt(acc)
        else:                                           # OP_PROJECT
            size = 0.0
            dot = 0.0
            for i in range(length):
                size += z[other + i] * z[other + i]
                dot += z[start + i] * z[other + i]
            size = np.sqrt(size)
            phi[j] = dot / size if size > ZERO_DIRECTION else 0.0


@njit(nogil=True, inline='always')
def _finite(s, a):
    for i in range(s.shape[0]):
        if not np.isfinite(s[i]):
            return False
    for i in range(a.shape[0]):
        if not np.isfinite(a[i]):
            return False
    return True


@njit(nogil=True, inline='always')
def _affine(big, s, a, out):
    """out <- big @ [s, a, 1]."""
    n, m = s.shape[0], a.shape[0]
    R, p = big.shape
    for r in range(R):
        acc = 0.0
        for c in range(n):
            acc += big[r, c] * s[c]
        for c in range(m):
            acc += big[r, n + c] * a[c]
        acc += big[r, p - 1]
        out[r] = acc


@njit(nogil=True, inline='always')
def _finish(out, logits, base, prior, whitened, logc, stationary, scratch, res, step, K, n):
    """The posterior, the next prior and the predicted means into ``res`` (one block row)
    from ``out`` = big @ x and the transition/initial logits at ``logits[base:]``."""
    Kn = K * n
    new_prior = res[K:2 * K]
    state_dependent = stationary.shape[0] == 0
    switch = 0.0
    ll = 0.0
    if step == 0:
        _initial_prior(logits, base + K * K, stationary, state_dependent, new_prior, K)
    else:
        ll = _posterior(out, whitened, prior, logc, scratch[:K], res[:K], 2 * Kn, K, n)
        switch = _propagate(logits, res[:K], stationary, state_dependent, scratch[K:2 * K],
                            new_prior, base, K)
    mean = res[2 * K + Kn:2 * K + Kn + n]
    mus = res[2 * K + Kn + n:2 * K + 2 * Kn + n]
    for i in range(Kn):
        res[2 * K + i] = out[Kn + i]
        mus[i] = out[i]
    for i in range(n):
        mean[i] = 0.0
    for k in range(K):
        for i in range(n):
            mean[i] += new_prior[k] * out[k * n + i]
    return switch, ll


@njit(nogil=True, inline='always')
def _initial_prior(out, base, stationary, state_dependent, new_prior, K):
    if state_dependent:
        mx = -np.inf
        for k in range(K):
            mx = max(mx, out[base + k])
        tot = 0.0
        for k in range(K):
            new_prior[k] = np.exp(out[base + k] - mx)
            tot += new_prior[k]
        for k in range(K):
            new_prior[k] /= tot
    else:
        for k in range(K):
            new_prior[k] = stationary[K, k]


@njit(nogil=True, inline='always')
def _posterior(out, whitened, prior, logc, lw, post, base, K, n):
    """post <- p(rho_{k-1} | ...) from the prior and the whitened residuals; returns the
    log-likelihood (less the filter's max log-normalizer)."""
    mx = -np.inf
    for k in range(K):
        q = 0.0
        for i in range(n):
            z = out[base + k * n + i] - whitened[k * n + i]
            q += z * z
        lw[k] = (np.log(prior[k]) if prior[k] > 0.0 else -np.inf) - 0.5 * q + logc[k]
        mx = max(mx, lw[k])
    tot = 0.0
    for k in range(K):
        post[k] = np.exp(lw[k] - mx) if mx > -np.inf else 1.0 / K
        tot += post[k]
    for k in range(K):
        post[k] /= tot
    return mx + np.log(tot)


@njit(nogil=True, inline='always')
def _propagate(out, post, stationary, state_dependent, row, new_prior, base, K):
    """new_prior <- post propagated through the transitions; returns the switch probability."""
    for j in range(K):
        new_prior[j] = 0.0
    stay = 0.0
    if state_dependent:
        for i in range(K):
            m = -np.inf
            for j in range(K):
                m = max(m, out[base + i * K + j])
            s = 0.0
            for j in range(K):
                row[j] = np.exp(out[base + i * K + j] - m)
                s += row[j]
            for j in range(K):
                new_prior[j] += post[i] * row[j] / s
            stay += post[i] * row[i] / s
    else:
        for i in range(K):
            for j in range(K):
                new_prior[j] += post[i] * stationary[i, j]
            stay += post[i] * stationary[i, i]
    return 1.0 - stay
