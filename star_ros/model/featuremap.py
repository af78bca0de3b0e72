"""Evaluating transition features phi(s): a linear pre-map, then per-output operations.

Every feature map is two stages.  First a linear pre-map of the state,
``z = s @ matrix + offset`` with ``matrix`` (n, p) and ``offset`` (p,); then output j of
phi is an operation on columns of z, given by row j of ``ops`` (d, 4) int64
``(code, start, length, other)``:

=============  ==========================================================================
``LINEAR``     ``phi_j = z[start]``
``ABS``        ``phi_j = |z[start]|``
``NORM``       ``phi_j = ||z[start:start+length]||`` (Euclidean)
``PROJECT``    ``phi_j = z[start:start+length] . u`` with ``u`` the unit vector along
               ``z[other:other+length]``; ``phi_j = 0`` when that direction's norm is at
               most :data:`ZERO_DIRECTION` (no direction: nothing is attributed to it)
=============  ==========================================================================

``ops = None`` means phi = z (every term linear): the fast path is one matrix product, and
it gives the same numbers as before nonlinear terms existed.  :func:`evaluate` is the numpy
batch form used everywhere features are computed (EM, filters, forecasts, the MPC rollout);
the online filter's compiled kernel has the scalar form (``onlinekernel.feature_row``),
which the tests hold to this one.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ['OP_LINEAR', 'OP_ABS', 'OP_NORM', 'OP_PROJECT', 'ZERO_DIRECTION', 'evaluate',
           'constant_outputs', 'check_ops', 'n_outputs']

OP_LINEAR, OP_ABS, OP_NORM, OP_PROJECT = 0, 1, 2, 3
#: a projection's direction whose norm is at most this (in the state's units) counts as zero
ZERO_DIRECTION = 1e-9


def n_outputs(matrix: np.ndarray, ops: Optional[np.ndarray]) -> int:
    """d, the number of features of a map with pre-map ``matrix`` (n, p) and ``ops``."""
    return matrix.shape[1] if ops is None else ops.shape[0]


def evaluate(states: np.ndarray, matrix: np.ndarray, offset: np.ndarray,
             ops: Optional[np.ndarray] = None) -> np.ndarray:
    """Raw features phi of a batch of states.

    Parameters
    ----------
    states : (..., n) states.
    matrix, offset : (n, p), (p,) the linear pre-map.
    ops : (d, 4) int64 operations (module docstring), or None for phi = z.

    Returns
    -------
    (..., d) raw (unstandardized) features.
    """
    z = states @ matrix + offset
    if ops is None:
        return z
    out = np.empty(z.shape[:-1] + (ops.shape[0],))
    for j, (code, start, length, other) in enumerate(ops.tolist()):
        if code == OP_LINEAR:
            out[..., j] = z[..., start]
        elif code == OP_ABS:
            out[..., j] = np.abs(z[..., start])
        elif code == OP_NORM:
            v = z[..., start:start + length]
            out[..., j] = np.sqrt((v * v).sum(-1))
        else:
            v, u = z[..., start:start + length], z[..., other:other + length]
            size = np.sqrt((u * u).sum(-1))
            has_direction = size > ZERO_DIRECTION
            out[..., j] = np.where(has_direction,
                                   (v * u).sum(-1) / np.where(has_direction, size, 1.0), 0.0)
    return out


def constant_outputs(matrix: np.ndarray, offset: np.ndarray, ops: Optional[np.ndarray]):
    """Which features are constants, and their values.

    Only linear outputs whose pre-map column is zero are constant (the bias); nonlinear
    outputs vary with the state and are standardized like any other column.

    Returns
    -------
    mask : (d,) bool
    values : (d,) the constant's value where ``mask``, else 0.
    """
    zero_column = np.all(matrix == 0, axis=0)                     # (p,)
    if ops is None:
        return zero_column, np.where(zero_column, offset, 0.0)
    linear = ops[:, 0] == OP_LINEAR
    col = ops[:, 1]
    mask = linear & zero_column[col]
    return mask, np.where(mask, offset[col], 0.0)


def check_ops(ops: np.ndarray, p: int) -> None:
    """Raise ValueError unless ``ops`` is a valid (d, 4) operation table over p columns."""
    if ops.ndim != 2 or ops.shape[1] != 4 or ops.dtype.kind not in 'iu':
        raise ValueError(f'feature_ops must be a (d, 4) integer array, got {ops.dtype} {ops.shape}')
    for j, (code, start, length, other) in enumerate(ops.tolist()):
        spans = [(start, length)] + ([(other, length)] if code == OP_PROJECT else [])
        if code not in (OP_LINEAR, OP_ABS, OP_NORM, OP_PROJECT) or length < 1 or (
                code in (OP_LINEAR, OP_ABS) and length != 1) or any(
                a < 0 or a + length > p for a, _ in spans):
            raise ValueError(f'feature_ops row {j} {[code, start, length, other]} is not an '
                             f'operation over {p} pre-map columns')
