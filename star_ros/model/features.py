"""Declared transition features phi(s) over named state dimensions.

Terms (as in a task spec's ``features`` list; a VECTOR is ``[a1, a2, ...]`` or
``[[a1, a2, ...], [b1, b2, ...]]`` meaning ``s[A] - s[B]``):

- ``'bias'`` (or ``{'bias': true}``): the constant 1;
- ``'NAME'`` or ``{'state': NAME}``: one state dimension;
- ``{'diff': [NAME_A, NAME_B]}``: ``s[NAME_A] - s[NAME_B]``;
- ``{'abs': NAME}``, ``{'abs': {'diff': [A, B]}}``: the absolute value;
- ``{'norm': VECTOR}``: the Euclidean norm (``[[gripper x, y], [block x, y]]``: a distance);
- ``{'project': {'vector': VECTOR, 'onto': VECTOR}}``: the component of ``vector`` along the
  unit direction of ``onto``, 0 when ``onto``'s norm is at most
  :data:`~.featuremap.ZERO_DIRECTION`;
- ``{'project': {'vector': VECTOR, 'direction': [u1, u2, ...]}}``: the component along a
  fixed direction (normalized here; linear, so it is one pre-map column).

A spec is a linear pre-map ``z = s @ matrix + offset`` (``matrix`` (n, p)) and, when any
term is nonlinear, an operation table ``ops`` (d, 4) (:mod:`.featuremap`).  For an all-linear
spec ``ops`` is None, p = d and ``phi(S) = S @ matrix + offset``, as it always was.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from . import featuremap
from .feature_terms import (FeatureSpecError, canonical_term, term_columns, term_name,
                            terms_from_arrays)

__all__ = ['FeatureSpec', 'FeatureSpecError']


def _premap(canon, state_names):
    """(matrix (n, p), offset (p,), ops (d, 4) or None) of canonical terms."""
    index = {name: i for i, name in enumerate(state_names)}
    columns, rows = [], []
    for term in canon:
        cols, (code, start, length, other) = term_columns(term, index)
        base = len(columns)
        rows.append((code, base + start, length, base + other))
        columns.extend(cols)
    matrix = np.zeros((len(state_names), len(columns)))
    offset = np.zeros(len(columns))
    for j, (coefficients, constant) in enumerate(columns):
        for i, c in coefficients.items():
            matrix[i, j] = c
        offset[j] = constant
    ops = None
    if any(r[0] != featuremap.OP_LINEAR for r in rows):
        ops = np.array(rows, dtype=np.int64)
        ops.setflags(write=False)
    matrix.setflags(write=False)
    offset.setflags(write=False)
    return matrix, offset, ops


@dataclass(frozen=True)
class FeatureSpec:
    """phi(s): declared terms over named state dimensions.  Build with :meth:`from_terms`."""

    terms: tuple
    state_names: tuple
    matrix: np.ndarray = field(repr=False, compare=False)   # (n, p) linear pre-map
    offset: np.ndarray = field(repr=False, compare=False)   # (p,)
    ops: Optional[np.ndarray] = field(default=None, repr=False, compare=False)  # (d, 4)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_terms(cls, terms: Sequence[Any], state_names: Sequence[str]) -> 'FeatureSpec':
        """Parse task-spec style terms against the state names (errors name the term)."""
        state_names = tuple(str(s) for s in state_names)
        if len(set(state_names)) != len(state_names):
            raise FeatureSpecError('features', f'state names are not unique: {list(state_names)}')
        if terms is None or len(terms) == 0:
            raise FeatureSpecError('features', 'at least one term is required')
        canon = tuple(canonical_term(t, state_names, i) for i, t in enumerate(terms))
        return cls(canon, state_names, *_premap(canon, state_names))

    @classmethod
    def all_states(cls, state_names_or_n, bias: bool = True) -> 'FeatureSpec':
        """phi(s) = [s, 1] (the default when a model is given no features)."""
        if isinstance(state_names_or_n, (int, np.integer)):
            names = [f's{i}' for i in range(int(state_names_or_n))]
        else:
            names = list(state_names_or_n)
        terms = [{'state': s} for s in names] + (['bias'] if bias else [])
        return cls.from_terms(terms, names)

    @classmethod
    def from_arrays(cls, matrix, offset, state_names=None, ops=None) -> 'FeatureSpec':
        """Recover the terms of a feature map (pre-map ``matrix`` (n, p), ``offset`` (p,),
        ``ops`` (d, 4) or None for ``phi(s) = s @ matrix + offset``)."""
        matrix = np.asarray(matrix, dtype=float)
        offset = np.asarray(offset, dtype=float)
        n = matrix.shape[0]
        names = list(state_names) if state_names is not None else [f's{i}' for i in range(n)]
        return cls.from_terms(terms_from_arrays(matrix, offset, ops, names), names)

    @classmethod
    def from_dict(cls, d: Mapping) -> 'FeatureSpec':
        return cls.from_terms(d['terms'], d['state_names'])

    def to_dict(self) -> dict:
        return {'terms': [dict(t) for t in self.terms], 'state_names': list(self.state_names)}

    # ----------------------------------------------------------------- properties
    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def dim(self) -> int:
        """d, the number of features."""
        return len(self.terms)

    @property
    def premap_dim(self) -> int:
        """p, the number of linear pre-map columns (d when every term is linear)."""
        return self.matrix.shape[1]

    @property
    def is_linear(self) -> bool:
        return self.ops is None

    @property
    def has_bias(self) -> bool:
        return bool(np.any(self.bias_mask & (self.constant_values != 0)))

    @property
    def bias_mask(self) -> np.ndarray:
        """(d,) bool: which features are constants (never standardized)."""
        return featuremap.constant_outputs(self.matrix, self.offset, self.ops)[0]

    @property
    def constant_values(self) -> np.ndarray:
        """(d,) the constant features' values (0 elsewhere)."""
        return featuremap.constant_outputs(self.matrix, self.offset, self.ops)[1]

    @property
    def names(self) -> list:
        return [term_name(t) for t in self.terms]

    def transform(self, states: np.ndarray) -> np.ndarray:
        """(..., n) states -> (..., d) raw features."""
        states = np.asarray(states, dtype=float)
        return featuremap.evaluate(states, self.matrix, self.offset, self.ops)

    def __eq__(self, other) -> bool:  # compare the declaration, not the derived arrays
        return (isinstance(other, FeatureSpec) and self.terms == other.terms
                and self.state_names == other.state_names)

    def __hash__(self) -> int:
        return hash((repr(self.terms), self.state_names))
