"""Compiled (numba) passes of EM's softmaxes over rows of *feature-major* data: the M-step's
weighted softmax regressions by row blocks and the E-step's transition probabilities by rows,
what the threads of :mod:`star_ros.model.parallel` run side by side.

Why feature-major.  A row block's value, gradient and Hessian are products of the features
(N rows by d) with per-row weights.  Stored as (d, N) every one of them is an axpy or a
contiguous dot product over the rows, which the compiler vectorizes; and one block is one
call that holds no GIL from start to end.  The row-major path (``SoftmaxRegressionTerms``,
eight numpy/BLAS calls per block, each giving up and retaking the GIL) does not scale from
two threads on short blocks (``bench/bench_parallel.py``'s "where the time goes").

The exponentials and logarithms are scalar functions written out for the vectorizer (numba
has no vector exp/log without Intel's SVML): the exp is ``kernels.exp_nonpositive``'s
polynomial, in one pass by a bit cast (written out again here, not imported: numba's on-disk
cache of these kernels would not see an edit of kernels.py); the log is the atanh series on
the mantissa.  Both
are within 1 and 3 ulp of numpy's (``test/model/test_softmaxkernels.py``).

Every kernel works on the rows ``bounds[b] .. bounds[b+1]`` of blocks ``b0 .. b1-1`` and
writes one result per block; the caller adds the blocks in block order, so the sums do not
depend on which thread ran which block.  The sums inside a block are vectorized (the
``reassoc`` flag): a fixed order for given data and block, another than BLAS's (~1e-16).
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

__all__ = ['exp_into', 'log_into', 'value_blocks', 'hessian_blocks', 'targets_blocks',
           'compact_blocks', 'transition_probs_rows', 'CHUNK']

#: rows per pass inside a block: the per-row work arrays stay in the L1/L2 cache
CHUNK = 512

# numba's defaults would block the vectorizer: 'python' error model checks every division
# for zero; strict float order keeps a dot product scalar.  No nnan/ninf: NaN stays NaN.
_FAST = {'reassoc', 'contract', 'nsz'}
_JIT = dict(cache=True, nogil=True, fastmath=_FAST, error_model='numpy')

LOG2E = 1.4426950408889634
LN2_HI = 6.93147180369123816490e-01
LN2_LO = 1.90821492927058770002e-10
LN2 = 0.6931471805599453
EXP_FLOOR = -708.0
#: log: adding this to the bits of x puts the mantissa in [sqrt(2)/2, sqrt(2)) (musl's trick)
_SQRT_HALF_BITS = 0x3FE6A09E667F3BCD
_LOG_SHIFT = 0x3FF0000000000000 - _SQRT_HALF_BITS
_MANTISSA = 0x000FFFFFFFFFFFFF


@intrinsic
def _bits_as_float(typingctx, x):
    """The float64 whose IEEE bits are the int64 ``x`` (a register move)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


@intrinsic
def _float_bits(typingctx, x):
    """The IEEE bits of the float64 ``x`` as an int64."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@njit(cache=True, nogil=True, fastmath={'contract'}, error_model='numpy')
def exp_nonpositive_scalar(x):
    """exp(x) for x <= 0 (the shifted logits), 0 below -708 (the softmax's weights there are
    below 1e-307 of the largest); 1 ulp of numpy's."""
    u = x if not x < EXP_FLOOR else EXP_FLOOR
    k = np.floor(u * LOG2E + 0.5)
    r = (u - k * LN2_HI) - k * LN2_LO
    p = 1.6059043836821613e-10             # Horner, 1/13! .. 1/0! (spelled out: a loop over
    p = p * r + 2.08767569878681e-09       # a tuple of constants does not vectorize)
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
    e = p * _bits_as_float((np.int64(k) + 1023) << 52)
    return e if not x < EXP_FLOOR else 0.0


@njit(cache=True, nogil=True, fastmath={'contract'}, error_model='numpy')
def log_normal_scalar(x):
    """log(x) for a normal positive x (the softmax's row sums, >= 1); 3 ulp of numpy's."""
    b = _float_bits(x) + _LOG_SHIFT
    e = (b >> 52) - 1023
    m = _bits_as_float((b & _MANTISSA) + _SQRT_HALF_BITS)     # in [sqrt(2)/2, sqrt(2))
    u = (m - 1.0) / (m + 1.0)                                 # |u| <= 0.172
    u2 = u * u
    q = 1.0 / 23.0                          # 2 atanh(u) = log(m): u^23 / 23 < 1e-19
    q = q * u2 + 1.0 / 21.0
    q = q * u2 + 1.0 / 19.0
    q = q * u2 + 1.0 / 17.0
    q = q * u2 + 1.0 / 15.0
    q = q * u2 + 1.0 / 13.0
    q = q * u2 + 1.0 / 11.0
    q = q * u2 + 1.0 / 9.0
    q = q * u2 + 1.0 / 7.0
    q = q * u2 + 1.0 / 5.0
    q = q * u2 + 1.0 / 3.0
    q = q * u2 + 1.0
    return e * LN2_HI + (e * LN2_LO + 2.0 * u * q)      # e * LN2_HI is exact


@njit(**_JIT)
def exp_into(x, out):
    """out = exp(x) for a flat array of x <= 0 (the scalar the kernels use, for tests)."""
    for i in range(x.shape[0]):
        out[i] = exp_nonpositive_scalar(x[i])


@njit(**_JIT)
def log_into(x, out):
    """out = log(x) for a flat array of normal x > 0 (the scalar the kernels use, for tests)."""
    for i in range(x.shape[0]):
        out[i] = log_normal_scalar(x[i])


@njit(inline='always', fastmath=_FAST, error_model='numpy')
def _logits(PhiT, W, c0, c1, Z):
    """Z[:, :c1-c0] = W @ PhiT[:, c0:c1] (axpys over the rows)."""
    K, d = W.shape
    m = c1 - c0
    for j in range(K):
        z = Z[j]
        w = W[j, 0]
        p = PhiT[0, c0:c1]
        for i in range(m):
            z[i] = w * p[i]
        for k in range(1, d):
            w = W[j, k]
            p = PhiT[k, c0:c1]
            for i in range(m):
                z[i] += w * p[i]


@njit(inline='always', fastmath=_FAST, error_model='numpy')
def _shifted_softmax(Z, PT, c0, c1, s, mx):
    """Z[:, :m] -= its column maxima (m = c1 - c0); PT[:, c0:c1] = exp(Z); s = the column
    sums of the exponentials."""
    K = Z.shape[0]
    m = c1 - c0
    z0 = Z[0]
    for i in range(m):
        mx[i] = z0[i]
    for j in range(1, K):
        z = Z[j]
        for i in range(m):
            mx[i] = max(mx[i], z[i])
    for i in range(m):
        s[i] = 0.0
    for j in range(K):
        z = Z[j]
        e = PT[j, c0:c1]
        for i in range(m):
            v = z[i] - mx[i]
            z[i] = v
            x = exp_nonpositive_scalar(v)
            e[i] = x
            s[i] += x


@njit(**_JIT)
def value_blocks(PhiT, LT, r, W, bounds, b0, b1, PT, f_out, g_out):
    """The data terms of a weighted softmax regression by blocks b0 .. b1-1: for each block
    ``f_out[b] = -sum_tj L_tj log softmax(W phi_t)_j`` and ``g_out[b]`` (K, d) its gradient
    ``sum_t (r_t p_t - l_t) phi_t^T``; ``PT`` (K, N) receives the probabilities (for
    :func:`hessian_blocks`).  ``PhiT`` (d, N) features, ``LT`` (K, N) weights, ``r`` (N,)
    their row sums, ``W`` (K, d), ``bounds`` (B+1,) the blocks' first rows."""
    K, d = W.shape
    Z = np.empty((K, CHUNK))
    C = np.empty((K, CHUNK))
    s = np.empty(CHUNK)
    mx = np.empty(CHUNK)
    for b in range(b0, b1):
        f = 0.0
        g = g_out[b]
        g[:, :] = 0.0
        for c0 in range(bounds[b], bounds[b + 1], CHUNK):
            c1 = min(c0 + CHUNK, bounds[b + 1])
            m = c1 - c0
            rc = r[c0:c1]
            _logits(PhiT, W, c0, c1, Z)
            _shifted_softmax(Z, PT, c0, c1, s, mx)
            for i in range(m):
                f += rc[i] * log_normal_scalar(s[i])
                s[i] = 1.0 / s[i]
            for j in range(K):
                z, p, l, c = Z[j], PT[j, c0:c1], LT[j, c0:c1], C[j]
                for i in range(m):
                    pj = p[i] * s[i]
                    p[i] = pj
                    f -= l[i] * z[i]
                    c[i] = rc[i] * pj - l[i]
            for j in range(K):
                c = C[j]
                for k in range(d):
                    x = PhiT[k, c0:c1]
                    acc = 0.0
                    for i in range(m):
                        acc += c[i] * x[i]
                    g[j, k] += acc
        f_out[b] = f


@njit(**_JIT)
def hessian_blocks(PhiT, PT, r, bounds, b0, b1, T_out):
    """The softmax Hessian's distinct entries by blocks b0 .. b1-1: ``T_out[b]``
    (d(d+1)/2, K(K+1)/2) = sum_t phi_a phi_b r_t (p_j delta_jl - p_j p_l) over a <= b
    (numpy.triu_indices(d) order) and j <= l (triu_indices(K)), the layout of
    ``softmax_regression.hessian_moments``; ``PT`` from :func:`value_blocks` at the same w.
    The pairwise feature products are formed per chunk, never stored."""
    d = PhiT.shape[0]
    K = PT.shape[0]
    Q = K * (K + 1) // 2
    C = np.empty((Q, CHUNK))
    x2 = np.empty(CHUNK)
    for b in range(b0, b1):
        T = T_out[b]
        T[:, :] = 0.0
        for c0 in range(bounds[b], bounds[b + 1], CHUNK):
            c1 = min(c0 + CHUNK, bounds[b + 1])
            m = c1 - c0
            rc = r[c0:c1]
            q = 0
            for j in range(K):
                pj = PT[j, c0:c1]
                c = C[q]
                for i in range(m):
                    rp = rc[i] * pj[i]
                    c[i] = rp - rp * pj[i]
                q += 1
                for l in range(j + 1, K):
                    pl = PT[l, c0:c1]
                    c = C[q]
                    for i in range(m):
                        c[i] = -(rc[i] * pj[i]) * pl[i]
                    q += 1
            ab = 0
            for u in range(d):
                xu = PhiT[u, c0:c1]
                for v in range(u, d):
                    xv = PhiT[v, c0:c1]
                    for i in range(m):
                        x2[i] = xu[i] * xv[i]
                    for q in range(Q):
                        c = C[q]
                        acc = 0.0
                        for i in range(m):
                            acc += x2[i] * c[i]
                        T[ab, q] += acc
                    ab += 1


@njit(cache=True, nogil=True, error_model='numpy')
def targets_blocks(L, bounds, b0, b1, prune, LT, r, kept):
    """The set-up of a regression by blocks b0 .. b1-1: ``LT`` (K, N) = L.T, ``r`` (N,) the
    row sums of ``L`` (N, K), ``kept[b]`` the block's rows of weight above ``prune``."""
    K = L.shape[1]
    for b in range(b0, b1):
        a, z = bounds[b], bounds[b + 1]
        rb = r[a:z]
        for j in range(K):
            src, dst = L[a:z, j], LT[j, a:z]
            for t in range(z - a):
                dst[t] = src[t]
        rb[:] = 0.0
        for j in range(K):
            row = LT[j, a:z]
            for t in range(z - a):
                rb[t] += row[t]
        n = 0
        for t in range(z - a):
            n += rb[t] > prune
        kept[b] = n


@njit(cache=True, nogil=True, error_model='numpy')
def compact_blocks(PhiT, LT, r, prune, bounds, new_bounds, b0, b1, PhiT_out, LT_out, r_out):
    """The rows of weight above ``prune`` of blocks b0 .. b1-1, in order, at
    ``new_bounds[b]`` of the outputs (the pruned regression's rows)."""
    d, K = PhiT.shape[0], LT.shape[0]
    for b in range(b0, b1):
        o = new_bounds[b]
        for t in range(bounds[b], bounds[b + 1]):
            if r[t] > prune:
                for k in range(d):
                    PhiT_out[k, o] = PhiT[k, t]
                for j in range(K):
                    LT_out[j, o] = LT[j, t]
                r_out[o] = r[t]
                o += 1


@njit(**_JIT)
def transition_probs_rows(PhiT, W, K, a, z, out):
    """``out[t, i, :] = softmax_j(W[i K + j] . phi_t)`` for the rows a .. z-1 (the E-step's
    state-dependent transition probabilities): ``PhiT`` (d, N) features, ``W`` (K*K, d) the
    components' logit weights (``Transitions.logit_weights``, source-major), ``out``
    (N, K, K)."""
    Z = np.empty((K * K, CHUNK))
    E = np.empty((K, CHUNK))
    s = np.empty(CHUNK)
    mx = np.empty(CHUNK)
    for c0 in range(a, z, CHUNK):
        c1 = min(c0 + CHUNK, z)
        m = c1 - c0
        _logits(PhiT, W, c0, c1, Z)
        for i in range(K):
            _shifted_softmax(Z[i * K:(i + 1) * K], E, 0, m, s, mx)
            for i_ in range(m):
                s[i_] = 1.0 / s[i_]
            for j in range(K):
                e, o = E[j], out[c0:c1, i, j]
                for t in range(m):
                    o[t] = e[t] * s[t]
