"""Feature terms of a task spec's ``features`` list: parsing, pre-map columns, names.

A term becomes one or more linear pre-map columns (over the state dimensions, plus a
constant) and one operation over them (:mod:`.featuremap`).  A *vector* (in ``norm`` and
``project``) is a list of state names ``[a1, a2, ...]`` or a list of two equal-length lists
``[[a1, a2, ...], [b1, b2, ...]]`` meaning ``s[A] - s[B]``.  Errors are
:class:`FeatureSpecError`, one line naming the term, e.g.
``features[3]: norm needs two lists of the same length, got 2 and 3``.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from .featuremap import OP_ABS, OP_LINEAR, OP_NORM, OP_PROJECT

__all__ = ['FeatureSpecError', 'canonical_term', 'term_columns', 'term_name', 'terms_from_arrays']

_FORMS = ("'bias', a state name, {state: NAME}, {diff: [A, B]}, {abs: NAME}, "
          "{abs: {diff: [A, B]}}, {norm: VECTOR}, {project: {vector: VECTOR, onto: VECTOR}} "
          "or {project: {vector: VECTOR, direction: [numbers]}}")


class FeatureSpecError(ValueError):
    """A feature term is malformed or names an unknown state dimension; ``key`` is the
    term's place (``features[3]``) or ``features``."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f'{key}: {message}')


def _name(value: Any, names: Sequence[str], key: str) -> str:
    if not isinstance(value, str) or value not in names:
        raise FeatureSpecError(key, f'unknown state name {value!r} (state names: {list(names)})')
    return value


def _vector(value: Any, names, key: str, what: str):
    """Canonical vector: ``[a, ...]`` or ``[[a, ...], [b, ...]]`` (a difference)."""
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, (list, tuple))
                                                          for v in value):
        lists = [list(v) for v in value]
        if len(lists) == 1:
            lists = lists[0]
        elif len(lists) != 2:
            raise FeatureSpecError(key, f'{what} needs one list of state names or two lists of '
                                        f'the same length, got {len(lists)} lists')
        elif len(lists[0]) != len(lists[1]) or not lists[0]:
            raise FeatureSpecError(key, f'{what} needs two lists of the same length, got '
                                        f'{len(lists[0])} and {len(lists[1])}')
        else:
            return [[_name(v, names, key) for v in lst] for lst in lists]
        value = lists
    if not isinstance(value, (list, tuple)) or not value:
        raise FeatureSpecError(key, f'{what} needs a list of state names or two lists of the '
                                    f'same length, got {value!r}')
    return [_name(v, names, key) for v in value]


def _vector_size(vector) -> int:
    return len(vector[0]) if isinstance(vector[0], list) else len(vector)


def _direction(value: Any, size: int, key: str) -> list:
    if (not isinstance(value, (list, tuple)) or len(value) != size or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value)):
        raise FeatureSpecError(key, f'project direction must be a list of {size} finite '
                                    f'numbers (one per vector entry), got {value!r}')
    if math.hypot(*value) == 0.0:
        raise FeatureSpecError(key, 'project direction has zero length')
    return [float(v) for v in value]


def _project(arg: Any, names, key: str) -> dict:
    if not isinstance(arg, Mapping) or set(arg) not in ({'vector', 'onto'},
                                                        {'vector', 'direction'}):
        raise FeatureSpecError(key, 'project needs {vector: VECTOR, onto: VECTOR} or '
                                    f'{{vector: VECTOR, direction: [numbers]}}, got {arg!r}')
    vector = _vector(arg['vector'], names, key, 'project vector')
    size = _vector_size(vector)
    if 'direction' in arg:
        return {'project': {'vector': vector, 'direction': _direction(arg['direction'], size, key)}}
    onto = _vector(arg['onto'], names, key, 'project onto')
    if _vector_size(onto) != size:
        raise FeatureSpecError(key, f'project vector and onto need the same length, got '
                                    f'{size} and {_vector_size(onto)}')
    return {'project': {'vector': vector, 'onto': onto}}


def _scalar(arg: Any, names, key: str, what: str) -> Any:
    """A state name or ``{diff: [A, B]}`` (the argument of ``abs``)."""
    if isinstance(arg, str):
        return _name(arg, names, key)
    if isinstance(arg, Mapping) and set(arg) == {'diff'}:
        pair = arg['diff']
        if isinstance(pair, (list, tuple)) and len(pair) == 2:
            return {'diff': [_name(pair[0], names, key), _name(pair[1], names, key)]}
    raise FeatureSpecError(key, f'{what} takes a state name or {{diff: [A, B]}}, got {arg!r}')


def canonical_term(term: Any, names: Sequence[str], index: int) -> dict:
    """The canonical (JSON-able dict) form of one term, checked against the state names."""
    key = f'features[{index}]'
    if isinstance(term, str):
        return {'bias': True} if term == 'bias' else {'state': _name(term, names, key)}
    if isinstance(term, Mapping) and len(term) == 1:
        (kind, arg), = term.items()
        if kind == 'bias':
            if arg is not True:
                raise FeatureSpecError(key, 'bias term must be `bias` or {bias: true}')
            return {'bias': True}
        if kind == 'state':
            return {'state': _name(arg, names, key)}
        if kind == 'diff':
            if not isinstance(arg, (list, tuple)) or len(arg) != 2:
                raise FeatureSpecError(key, f'diff needs exactly two state names, got {arg!r}')
            return {'diff': [_name(arg[0], names, key), _name(arg[1], names, key)]}
        if kind == 'abs':
            return {'abs': _scalar(arg, names, key, 'abs')}
        if kind == 'norm':
            return {'norm': _vector(arg, names, key, 'norm')}
        if kind == 'project':
            return _project(arg, names, key)
    raise FeatureSpecError(key, f'cannot parse term {term!r}; expected {_FORMS}')


# ------------------------------------------------------------------ pre-map columns
def _vector_columns(vector, index: dict) -> list:
    """One column ({state index: coefficient}, constant) per entry of a canonical vector."""
    if isinstance(vector[0], list):
        return [_accumulate({}, [(index[a], 1.0), (index[b], -1.0)])
                for a, b in zip(*vector)]
    return [{index[a]: 1.0} for a in vector]


def _accumulate(col: dict, pairs) -> dict:
    for i, c in pairs:
        col[i] = col.get(i, 0.0) + c
    return col


def term_columns(term: dict, index: dict):
    """(columns, op) of a canonical term: columns are ({state index: coefficient},
    constant) pairs; op is (code, start, length, other) relative to the term's first column."""
    if 'bias' in term:
        return [({}, 1.0)], (OP_LINEAR, 0, 1, 0)
    if 'state' in term:
        return [({index[term['state']]: 1.0}, 0.0)], (OP_LINEAR, 0, 1, 0)
    if 'diff' in term:
        return [(_vector_columns([[term['diff'][0]], [term['diff'][1]]], index)[0], 0.0)], \
            (OP_LINEAR, 0, 1, 0)
    if 'abs' in term:
        inner, _ = term_columns(term['abs'] if isinstance(term['abs'], dict)
                                else {'state': term['abs']}, index)
        return inner, (OP_ABS, 0, 1, 0)
    if 'norm' in term:
        cols = _vector_columns(term['norm'], index)
        return [(c, 0.0) for c in cols], (OP_NORM, 0, len(cols), 0)
    proj = term['project']
    cols = _vector_columns(proj['vector'], index)
    if 'onto' in proj:
        onto = _vector_columns(proj['onto'], index)
        return [(c, 0.0) for c in cols + onto], (OP_PROJECT, 0, len(cols), len(cols))
    unit = np.asarray(proj['direction']) / np.linalg.norm(proj['direction'])
    fixed: dict = {}
    for u, col in zip(unit.tolist(), cols):       # linear: folded into one column
        _accumulate(fixed, [(i, u * c) for i, c in col.items()])
    return [(fixed, 0.0)], (OP_LINEAR, 0, 1, 0)


def _vector_name(vector) -> str:
    if isinstance(vector[0], list):
        return f"[{','.join(vector[0])}]-[{','.join(vector[1])}]"
    return f"[{','.join(vector)}]"


def term_name(term: dict) -> str:
    """A short readable name: ``x``, ``x-y``, ``|x-y|``, ``norm([a,b]-[c,d])``, ..."""
    if 'bias' in term:
        return 'bias'
    if 'state' in term:
        return term['state']
    if 'diff' in term:
        return f"{term['diff'][0]}-{term['diff'][1]}"
    if 'abs' in term:
        inner = term['abs']
        return f"|{inner if isinstance(inner, str) else term_name(inner)}|"
    if 'norm' in term:
        return f"norm({_vector_name(term['norm'])})"
    proj = term['project']
    along = (_vector_name(proj['onto']) if 'onto' in proj
             else '(' + ','.join(f'{v:g}' for v in proj['direction']) + ')')
    return f"proj({_vector_name(proj['vector'])} on {along})"


# ------------------------------------------------------------------ recovery from arrays
def _decode_column(col: np.ndarray, constant: float, names):
    """'bias', a state name, a (name, name) difference, or None for anything else."""
    nz = np.flatnonzero(col)
    if nz.size == 0 and constant == 1.0:
        return 'bias'
    if constant != 0:
        return None
    if nz.size == 1 and col[nz[0]] == 1.0:
        return names[nz[0]]
    if nz.size == 2 and sorted(col[nz]) == [-1.0, 1.0]:
        return (names[nz[col[nz] > 0][0]], names[nz[col[nz] < 0][0]])
    return None


def _decode_vector(matrix, offset, start: int, length: int, names):
    parts = [_decode_column(matrix[:, c], offset[c], names) for c in range(start, start + length)]
    if all(isinstance(p, str) and p != 'bias' for p in parts):
        return parts
    if all(isinstance(p, tuple) for p in parts):
        return [[p[0] for p in parts], [p[1] for p in parts]]
    return None


def terms_from_arrays(matrix, offset, ops, names) -> list:
    """The terms of a feature map (pre-map ``matrix`` (n, p), ``offset`` (p,), ``ops`` (d, 4)
    or None); raises FeatureSpecError for a map no term list makes (e.g. a fixed-direction
    projection: pass its FeatureSpec instead)."""
    rows = ([(OP_LINEAR, j, 1, 0) for j in range(matrix.shape[1])] if ops is None
            else [tuple(r) for r in np.asarray(ops).tolist()])
    terms = []
    for j, (code, start, length, other) in enumerate(rows):
        if code in (OP_LINEAR, OP_ABS):
            part = _decode_column(matrix[:, start], offset[start], names)
            term = ({'bias': True} if part == 'bias' else {'state': part} if isinstance(part, str)
                    else {'diff': list(part)} if part is not None else None)
            if term is not None and code == OP_ABS:
                term = None if 'bias' in term else {'abs': term.get('state', term)}
        elif code == OP_NORM:
            vec = _decode_vector(matrix, offset, start, length, names)
            term = None if vec is None else {'norm': vec}
        else:
            vec = _decode_vector(matrix, offset, start, length, names)
            onto = _decode_vector(matrix, offset, other, length, names)
            term = None if vec is None or onto is None else {
                'project': {'vector': vec, 'onto': onto}}
        if term is None:
            raise FeatureSpecError(f'feature column {j}', 'is not a term a feature spec can '
                                   'declare (pass the FeatureSpec itself)')
        terms.append(term)
    return terms
