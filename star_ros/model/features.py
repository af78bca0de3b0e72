"""Declared transition features phi(s) = M^T s + o (a linear map of the state plus a bias).

Terms (as in a task spec's ``features`` list):

- ``'bias'`` (or ``{'bias': true}``): the constant 1;
- ``'NAME'`` or ``{'state': NAME}``: one state dimension;
- ``{'diff': [NAME_A, NAME_B]}``: ``s[NAME_A] - s[NAME_B]``.

Every term is linear in ``s`` (plus a constant), so ``phi(S) = S @ matrix + offset`` for a
``(N, n)`` batch of states: ``matrix`` has shape ``(n, d)``, ``offset`` shape ``(d,)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ['FeatureSpec', 'FeatureSpecError']


class FeatureSpecError(ValueError):
    """A feature term is malformed or names an unknown state dimension."""


def _canonical_term(term: Any, state_names: Sequence[str], index: int) -> dict:
    names = list(state_names)

    def check(name: Any) -> str:
        if not isinstance(name, str) or name not in names:
            raise FeatureSpecError(
                f'features[{index}]: unknown state name {name!r} (state names: {names})')
        return name

    if isinstance(term, str):
        if term == 'bias':
            return {'bias': True}
        return {'state': check(term)}
    if isinstance(term, Mapping):
        keys = set(term)
        if keys == {'bias'}:
            if term['bias'] is not True:
                raise FeatureSpecError(f'features[{index}]: bias term must be `bias` or {{bias: true}}')
            return {'bias': True}
        if keys == {'state'}:
            return {'state': check(term['state'])}
        if keys == {'diff'}:
            pair = term['diff']
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise FeatureSpecError(f'features[{index}]: diff needs exactly two state names, got {pair!r}')
            return {'diff': [check(pair[0]), check(pair[1])]}
    raise FeatureSpecError(
        f"features[{index}]: cannot parse term {term!r}; expected 'bias', a state name, "
        "{state: NAME} or {diff: [NAME_A, NAME_B]}")


@dataclass(frozen=True)
class FeatureSpec:
    """phi(s): declared terms over named state dimensions.  Build with :meth:`from_terms`."""

    terms: tuple
    state_names: tuple
    matrix: np.ndarray = field(repr=False, compare=False)   # (n, d)
    offset: np.ndarray = field(repr=False, compare=False)   # (d,)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_terms(cls, terms: Sequence[Any], state_names: Sequence[str]) -> 'FeatureSpec':
        """Parse task-spec style terms against the state names (errors name the term)."""
        state_names = tuple(str(s) for s in state_names)
        if len(set(state_names)) != len(state_names):
            raise FeatureSpecError(f'state names are not unique: {list(state_names)}')
        if terms is None or len(terms) == 0:
            raise FeatureSpecError('features: at least one term is required')
        canon = tuple(_canonical_term(t, state_names, i) for i, t in enumerate(terms))
        n, d = len(state_names), len(canon)
        matrix = np.zeros((n, d))
        offset = np.zeros(d)
        index = {name: i for i, name in enumerate(state_names)}
        for j, t in enumerate(canon):
            if 'bias' in t:
                offset[j] = 1.0
            elif 'state' in t:
                matrix[index[t['state']], j] = 1.0
            else:
                a, b = t['diff']
                matrix[index[a], j] += 1.0
                matrix[index[b], j] -= 1.0
        matrix.setflags(write=False)
        offset.setflags(write=False)
        return cls(canon, state_names, matrix, offset)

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
    def from_arrays(cls, matrix, offset, state_names=None) -> 'FeatureSpec':
        """Recover the terms of a feature map ``phi(s) = s @ matrix + offset``."""
        matrix = np.asarray(matrix, dtype=float)
        offset = np.asarray(offset, dtype=float)
        n, d = matrix.shape
        names = list(state_names) if state_names is not None else [f's{i}' for i in range(n)]
        terms = []
        for j in range(d):
            col = matrix[:, j]
            nz = np.flatnonzero(col)
            if nz.size == 0 and offset[j] == 1.0:
                terms.append('bias')
            elif nz.size == 1 and col[nz[0]] == 1.0 and offset[j] == 0:
                terms.append({'state': names[nz[0]]})
            elif nz.size == 2 and offset[j] == 0 and sorted(col[nz]) == [-1.0, 1.0]:
                a = nz[col[nz] > 0][0]
                b = nz[col[nz] < 0][0]
                terms.append({'diff': [names[a], names[b]]})
            else:
                raise FeatureSpecError(f'feature column {j} is not a state, diff or bias term')
        return cls.from_terms(terms, names)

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
        return len(self.terms)

    @property
    def has_bias(self) -> bool:
        return bool(np.any(self.offset != 0))

    @property
    def bias_mask(self) -> np.ndarray:
        """(d,) bool: which features are constants (never standardized)."""
        return np.all(self.matrix == 0, axis=0)

    @property
    def names(self) -> list:
        out = []
        for t in self.terms:
            if 'bias' in t:
                out.append('bias')
            elif 'state' in t:
                out.append(t['state'])
            else:
                out.append(f"{t['diff'][0]}-{t['diff'][1]}")
        return out

    def transform(self, states: np.ndarray) -> np.ndarray:
        """(..., n) states -> (..., d) raw features."""
        states = np.asarray(states, dtype=float)
        return states @ self.matrix + self.offset

    def __eq__(self, other) -> bool:  # compare the declaration, not the derived arrays
        return (isinstance(other, FeatureSpec) and self.terms == other.terms
                and self.state_names == other.state_names)

    def __hash__(self) -> int:
        return hash((repr(self.terms), self.state_names))
