"""Compiled (numba) smoother over a range of sequences of the packed layout, writing into
arrays the caller allocates: what the threads of :mod:`star_ros.model.parallel` run side by
side on disjoint ranges (every kernel releases the GIL).

Sequences ``r0 .. r1-1`` (ranks, longest first) occupy rows ``offsets[t] + r`` of every time
block t they are alive in, so two ranges never write the same row.  The arithmetic of each
sequence is that of ``kernels.posterior_scaled`` (the same recursions, step for step): a
sequence's marginals and log-likelihood do not depend on how the sequences are split.
The emissions come in already shifted and exponentiated (:func:`shifted_exp_into`, per block
of rows) so that the split into threads does not touch them either.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit

from . import kernels
from .kernelcache import cached_kernel
from .kernels import LOG_RESCALE, RESCALE, check_phases, exp_nonpositive

__all__ = ['shifted_exp_into', 'posterior_range']


@njit(cache=True, nogil=True)
def shifted_exp_into(log_E, E, row_max):
    """E = exp(log_E - row max) and row_max = the row maxima, for a block of rows (N, K)."""
    N, K = log_E.shape
    for row in range(N):
        m = log_E[row, 0]
        for j in range(1, K):
            v = log_E[row, j]
            m = v if v > m else m
        row_max[row] = m
        for j in range(K):
            E[row, j] = log_E[row, j] - m
    exp_nonpositive(E.ravel())


@njit(nogil=True, inline='always')
def forward_range(batch_sizes, offsets, S, pi, E, trans, const, scale, row_max, alpha, vsum,
                  ll, r0, r1, K):
    """``kernels.scaled_forward`` for sequences r0..r1-1 into the given arrays (``pi`` the
    initial probabilities of these sequences, (r1 - r0, K)); returns ok."""
    ok = True
    Tmax = batch_sizes.shape[0]
    for r in range(r0, r1):
        ll[r] = 0.0
    for t in range(Tmax):
        hi = min(r1, batch_sizes[t])
        if hi <= r0:
            break                              # batch sizes never grow: all ended
        o = offsets[t]
        op = offsets[t - 1] if t > 0 else 0
        n_next = batch_sizes[t + 1] if t + 1 < Tmax else 0
        for r in range(r0, hi):
            row = o + r
            c = 0.0
            if t == 0:
                for j in range(K):
                    acc = pi[r - r0, j] * E[row, j]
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
    for t in range(Tmax):
        hi = min(r1, batch_sizes[t])
        for r in range(r0, hi):
            row = offsets[t] + r
            inv = 1.0 / vsum[row]
            for j in range(K):
                alpha[row, j] *= inv
    return ok


@njit(nogil=True, inline='always')
def backward_range(batch_sizes, offsets, S, E, trans, const, alpha, scale, beta, gamma, xi,
                   r0, r1, K):
    """``kernels.scaled_backward`` for sequences r0..r1-1 (``beta`` ones on entry)."""
    v = np.empty(K)
    for t in range(batch_sizes.shape[0] - 1, 0, -1):
        o = offsets[t]
        op = offsets[t - 1]
        for r in range(r0, min(r1, batch_sizes[t])):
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
    for t in range(batch_sizes.shape[0]):
        for r in range(r0, min(r1, batch_sizes[t])):
            row = offsets[t] + r
            c = 0.0
            for k in range(K):
                g = alpha[row, k] * beta[row, k]
                gamma[row, k] = g
                c += g
            inv = 1.0 / c
            for k in range(K):
                gamma[row, k] *= inv


_RANGE: dict = {}


def posterior_range(K: int) -> Callable:
    """The range smoother compiled for K phases (K a compile-time constant, as in
    ``kernels.recursions``): ``(batch_sizes, offsets, S, log_pi (S, K), E (N, K), row_max (N,),
    trans (M, K, K), const, r0, r1, alpha, scale, vsum, beta, ll, gamma, xi) -> ok``, the
    outputs ``alpha, beta, gamma`` (N, K), ``scale, vsum`` (N,), ``ll`` (S,), ``xi``
    (K, N-S, K) written for the rows of sequences r0..r1-1 (``beta`` ones on entry); with ok
    False the marginals are not computed (the caller falls back to log space)."""
    fn = _RANGE.get(K)
    if fn is None:
        fn = _RANGE[K] = _compile_range(int(K))
    return fn


def _compile_range(K: int) -> Callable:
    def smoother_range(batch_sizes, offsets, S, log_pi, E, row_max, trans, const, r0, r1,
                       alpha, scale, vsum, beta, ll, gamma, xi):
        check_phases(log_pi, E, trans, K)
        pi = np.empty((r1 - r0, K))
        for r in range(r0, r1):
            for k in range(K):
                pi[r - r0, k] = log_pi[r, k]
        exp_nonpositive(pi.ravel())
        ok = forward_range(batch_sizes, offsets, S, pi, E, trans, const, scale, row_max, alpha,
                           vsum, ll, r0, r1, K)
        if ok:
            backward_range(batch_sizes, offsets, S, E, trans, const, alpha, scale, beta, gamma,
                           xi, r0, r1, K)
        return ok

    # cached per K and per the sources of this file and of kernels.py, whose functions it
    # calls and inlines (kernelcache.py says why)
    return cached_kernel(smoother_range, K, [__file__, kernels.__file__])
