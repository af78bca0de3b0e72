"""Compiled (numba) time recursions over the packed layout: the vectorized exp, the scaled
forward pass, the fused backward pass with the smoothed and pairwise marginals, and Viterbi.
(The per-row passes of the M-step and the batch model terms are in ``rowkernels.py``, the
smoother over a range of sequences in ``rangekernels.py``, the online update in
``onlinekernel.py``.)

These are the only implementations of the probability-space recursions (``hmm.py`` calls them;
its log-space functions are the reference and the fallback for underflow).  Compiled on first
use and cached on disk (``cache=True``; ``NUMBA_CACHE_DIR`` chooses where when the package
directory is read-only), so only the first run on a machine pays the compile time, which
``bench/bench_model.py`` reports.  In the packed layout the predecessor of row
``offsets[t] + r`` is ``offsets[t-1] + r`` (the sequences alive at t are a prefix of those
alive at t - 1).  ``trans`` is (N-S, K, K), or (1, K, K) with ``const`` for one matrix.
The recursions take the number of phases K as an argument and are inlined into the entry
points of :func:`recursions`, compiled once per K with K a constant.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
from numba import njit

from .kernelcache import cached_kernel

__all__ = ['exp_nonpositive', 'shifted_exp', 'scaled_forward', 'scaled_backward',
           'viterbi_pass', 'Recursions', 'recursions']


# exp(x) for x <= 0 without a libm call per element: numba (without Intel's SVML) calls the
# scalar exp, ~6 ns each; this loop compiles to SIMD code, ~1 ns per element.  Range reduction
# x = k ln2 + r (|r| <= ln2/2, k by the round-to-integer shift), exp(r) by its Taylor series to
# r^13 (truncation < 3e-18), 2^k from the exponent bits.  Within 1 ulp of numpy's exp on
# [-708, 0] (test_kernel_numerics.py); below -708 (a relative weight under 3e-308) it returns 0.
# fastmath allows only 'contract' (fused multiply-adds): reassociation would fold the
# round-to-integer shift away.
LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01           # ln 2 = LN2_HI + LN2_LO, LN2_HI with 32 bits
LN2_LO = 1.90821492927058770002e-10
ROUND_SHIFT = 6755399441055744.0               # 1.5 * 2^52: v + it - it rounds v to an integer
EXP_FLOOR = -708.0


@njit(cache=True, nogil=True, fastmath={'contract'})
def exp_nonpositive(x):
    """x <- exp(x) in place, for a flat array of x <= 0 (NaN stays NaN)."""
    n = x.shape[0]
    pow2 = np.empty(n, dtype=np.int64)
    for i in range(n):
        v = x[i]
        u = v if not v < EXP_FLOOR else EXP_FLOOR   # NaN stays NaN
        k = (u * LOG2E + ROUND_SHIFT) - ROUND_SHIFT
        r = (u - k * LN2_HI) - k * LN2_LO
        p = 1.6059043836821613e-10             # Horner, 1/13! .. 1/0! (spelled out: a loop
        p = p * r + 2.08767569878681e-09       # over a tuple of constants does not vectorize)
        p = p * r + 2.505210838544172e-08
        p = p * r + 2.755731922398589e-07
        p = p * r + 2.755731922398589e-06
        p = p * r + 2.48015873015873e-05
        p = p * r + 0.0001984126984126984
        p = p * r + 0.001388888888888889
        p = p * r + 0.008333333333333333
        p = p * r + 0.041666666666666664
        p = p * r + 0.16666666666666666
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        pow2[i] = (np.int64(k) + 1023) << 52
        x[i] = p if not v < EXP_FLOOR else 0.0
    scale = pow2.view(np.float64)
    for i in range(n):
        x[i] *= scale[i]


@njit(nogil=True, inline='always')
def shifted_exp(log_E, row_max, K):
    """E = exp(log_E - row max) (N, K), the emissions of the scaled recursions; the row
    maxima are written into ``row_max`` (N,)."""
    N = log_E.shape[0]
    E = np.empty((N, K))
    for row in range(N):
        m = log_E[row, 0]
        for j in range(1, K):
            v = log_E[row, j]
            m = v if v > m else m
        row_max[row] = m
        for j in range(K):
            E[row, j] = log_E[row, j] - m
    exp_nonpositive(E.ravel())
    return E


RESCALE = 2.0 ** 64                            # exact: rescaling by it adds no rounding
LOG_RESCALE = 64 * 0.6931471805599453


@njit(nogil=True, inline='always')
def scaled_forward(batch_sizes, offsets, S, log_pi, E, trans, const, scale, row_max, K):
    """The forward pass over E = exp(log_E - row max): (alpha (N, K) filtered posteriors,
    per-sequence log-likelihoods (S,) in packed order, ok: every normalizer positive and
    finite -- else the caller falls back to log space); the per-step normalizers
    c_t = sum_j (alpha_{t-1} P_t)_j E_t(j) go into ``scale`` (N,).

    The recursion v_t = (v_{t-1} P_t) E_t runs on unnormalized rows of ``alpha`` (normalizing
    every step would put a division into the loop-carried chain); a row whose sum falls below
    2^-64 is multiplied by 2^64, which is exact, and every row is normalized in a second pass.
    The log-likelihood is log sum v_T plus the row maxima less the rescalings: one log per
    sequence, not one per step."""
    N = E.shape[0]
    pi = np.empty((S, K))
    for r in range(S):
        for k in range(K):
            pi[r, k] = log_pi[r, k]
    exp_nonpositive(pi.ravel())
    alpha = np.empty((N, K))
    vsum = np.empty(N)                         # sum of row v_t after any rescaling
    ll = np.zeros(S)
    ok = True
    Tmax = batch_sizes.shape[0]
    for t in range(Tmax):
        o = offsets[t]
        op = offsets[t - 1] if t > 0 else 0
        n_next = batch_sizes[t + 1] if t + 1 < Tmax else 0
        for r in range(batch_sizes[t]):
            row = o + r
            c = 0.0
            if t == 0:
                for j in range(K):
                    acc = pi[r, j] * E[row, j]
                    alpha[row, j] = acc
                    c += acc
                prev_sum = 1.0
            else:
                prev = op + r
                tr = 0 if const else row - S
                for j in range(K):
                    acc = 0.0
                    for i in range(K):
                        acc += alpha[prev, i] * trans[tr, i, j]
                    acc *= E[row, j]
                    alpha[row, j] = acc
                    c += acc
                prev_sum = vsum[prev]
            ll[r] += row_max[row]
            if not (c > 0.0 and c < np.inf):
                ok = False
                c = 1.0
            scale[row] = c / prev_sum
            while c < 1.0 / RESCALE:
                c *= RESCALE
                ll[r] -= LOG_RESCALE
                for j in range(K):
                    alpha[row, j] *= RESCALE
            vsum[row] = c
            if r >= n_next:                    # the last step of sequence r
                ll[r] += np.log(c)
    for row in range(N):
        inv = 1.0 / vsum[row]
        for j in range(K):
            alpha[row, j] *= inv
    return alpha, ll, ok


@njit(nogil=True, inline='always')
def scaled_backward(batch_sizes, offsets, S, E, trans, const, alpha, scale, K):
    """(gamma (N, K), xi (K, N-S, K) source-major) from the scaled forward pass:
    xi_t(i, j) = alpha_{t-1}(i) P_t(i, j) E_t(j) beta_t(j) / c_t."""
    N = E.shape[0]
    beta = np.ones((N, K))
    xi = np.empty((K, N - S, K))
    v = np.empty(K)
    for t in range(batch_sizes.shape[0] - 1, 0, -1):
        o = offsets[t]
        op = offsets[t - 1]
        for r in range(batch_sizes[t]):
            row = o + r
            prev = op + r
            tr = 0 if const else row - S
            inv = 1.0 / scale[row]
            for j in range(K):
                v[j] = E[row, j] * beta[row, j] * inv
            for i in range(K):
                acc = 0.0
                a = alpha[prev, i]
                for j in range(K):
                    p = trans[tr, i, j] * v[j]
                    acc += p
                    xi[i, row - S, j] = a * p
                beta[prev, i] = acc
    gamma = np.empty((N, K))
    for row in range(N):
        c = 0.0
        for k in range(K):
            g = alpha[row, k] * beta[row, k]
            gamma[row, k] = g
            c += g
        inv = 1.0 / c
        for k in range(K):
            gamma[row, k] *= inv
    return gamma, xi


@njit(nogil=True, inline='always')
def viterbi_pass(batch_sizes, offsets, S, log_pi, log_E, log_trans, const, K):
    """(path (N,), best log-probability (S,) in packed order), max-product in log space."""
    N = log_E.shape[0]
    delta = np.empty((N, K))
    bp = np.empty((N, K), dtype=np.int64)     # rows < S (t = 0) are never read
    for r in range(S):
        for k in range(K):
            delta[r, k] = log_pi[r, k] + log_E[r, k]
    Tmax = batch_sizes.shape[0]
    for t in range(1, Tmax):
        o = offsets[t]
        op = offsets[t - 1]
        for r in range(batch_sizes[t]):
            row = o + r
            prev = op + r
            tr = 0 if const else row - S
            for j in range(K):
                best = -np.inf
                arg = 0
                for i in range(K):            # selects, not branches: which i wins is data
                    sc = delta[prev, i] + log_trans[tr, i, j]
                    better = sc > best
                    arg = i if better else arg
                    best = sc if better else best
                delta[row, j] = best + log_E[row, j]
                bp[row, j] = arg
    path = np.empty(N, dtype=np.int64)
    best_lp = np.empty(S)
    for t in range(Tmax - 1, -1, -1):
        o = offsets[t]
        b = batch_sizes[t]
        nb = batch_sizes[t + 1] if t + 1 < Tmax else 0
        on = offsets[t + 1] if t + 1 < Tmax else 0
        for r in range(nb):                    # continuing: the successor's back-pointer
            path[o + r] = bp[on + r, path[on + r]]
        for r in range(nb, b):                 # sequences ending at t
            row = o + r
            arg = 0
            best = delta[row, 0]
            for k in range(1, K):
                if delta[row, k] > best:
                    best = delta[row, k]
                    arg = k
            path[row] = arg
            best_lp[r] = best
    return path, best_lp


class Recursions(NamedTuple):
    """The compiled entry points for one number of phases K (see :func:`recursions`); each
    takes ``(batch_sizes, offsets, S, log_pi (S, K), log_E (N, K), trans (M, K, K), const)``
    (``trans`` as logs for Viterbi)."""
    forward_scaled: Callable      # -> alpha (N, K), norm (2, N): c_t and max_t, ll (S,), ok
    posterior_scaled: Callable    # -> gamma (N, K), xi (K, N-S, K), alpha, ll (S,), ok
    viterbi_packed: Callable      # -> path (N,), best log-probability (S,)


_RECURSIONS: dict = {}


def recursions(K: int) -> Recursions:
    """The filter, smoother and Viterbi compiled for K phases.  K is a compile-time constant
    of each (the functions above are inlined into them), so the K x K loops unroll: a quarter
    of a 200-step filter at K = 3.  Compiled once per K on first use and cached on disk."""
    rec = _RECURSIONS.get(K)
    if rec is None:
        rec = _RECURSIONS[K] = _compile_recursions(int(K))
    return rec


@njit(nogil=True, inline='always')
def check_phases(log_pi, log_E, trans, K):
    if log_E.shape[1] != K or log_pi.shape[1] != K or trans.shape[1] != K or trans.shape[2] != K:
        raise ValueError('recursions: log_pi, log_E and trans must have K phases')


def _compile_recursions(K: int) -> Recursions:
    # The entry points close over K alone (module-level functions are globals): a closure
    # over another dispatcher would not be found in numba's on-disk cache by a new process.
    # Each is cached under its own name per K (kernelcache.py says why).
    def forward_scaled(batch_sizes, offsets, S, log_pi, log_E, trans, const):
        """The filter: (alpha (N, K), norm (2, N) = the normalizers c_t and the row maxima of
        log_E (log p(s_{t+1} | past) = log c_t + max_t), log-likelihoods (S,), ok)."""
        check_phases(log_pi, log_E, trans, K)
        N = log_E.shape[0]
        norm = np.empty((2, N))
        E = shifted_exp(log_E, norm[1], K)
        alpha, ll, ok = scaled_forward(batch_sizes, offsets, S, log_pi, E, trans, const,
                                       norm[0], norm[1], K)
        return alpha, norm, ll, ok

    def posterior_scaled(batch_sizes, offsets, S, log_pi, log_E, trans, const):
        """The smoother in one call: (gamma (N, K), xi (K, N-S, K) source-major, alpha (N, K),
        log-likelihoods (S,), ok) -- with ok False the marginals are not computed (the caller
        falls back to log space)."""
        check_phases(log_pi, log_E, trans, K)
        N = log_E.shape[0]
        row_max = np.empty(N)
        scale = np.empty(N)
        E = shifted_exp(log_E, row_max, K)
        alpha, ll, ok = scaled_forward(batch_sizes, offsets, S, log_pi, E, trans, const, scale,
                                       row_max, K)
        if not ok:
            return alpha, np.empty((K, 0, K)), alpha, ll, ok
        gamma, xi = scaled_backward(batch_sizes, offsets, S, E, trans, const, alpha, scale, K)
        return gamma, xi, alpha, ll, ok

    def viterbi_packed(batch_sizes, offsets, S, log_pi, log_E, log_trans, const):
        """(path (N,), best log-probability (S,) in packed order)."""
        check_phases(log_pi, log_E, log_trans, K)
        return viterbi_pass(batch_sizes, offsets, S, log_pi, log_E, log_trans, const, K)

    return Recursions(*(cached_kernel(fn, K, [__file__])
                        for fn in (forward_scaled, posterior_scaled, viterbi_packed)))
