"""The checks every spec section shares (task specs and their ``control:`` section alike):
numbers, integers, mappings, known keys, relative topic names, names out of a list.

Each raises ``error(f'{source}: {key}: {message}')``: :class:`TaskSpecError` unless another
class is given (``control.spec`` gives ``ControlSpecError`` and keys under ``control.``).
"""
from __future__ import annotations

import math
from typing import Iterable, Sequence

from .ros_names import relative_topic_problem

__all__ = ['TaskSpecError', 'check_integer', 'check_known_keys', 'check_mapping', 'check_name',
           'check_number', 'check_relative', 'short', 'spec_error']


class TaskSpecError(ValueError):
    """An invalid task spec; the message names the file and the key."""


def spec_error(source: str, key: str, msg: str, error: type = TaskSpecError) -> ValueError:
    return error(f'{source}: {key}: {msg}' if key else f'{source}: {msg}')


def short(value) -> str:
    """``repr(value)``, cut to 40 characters (an error message stays one readable line)."""
    text = repr(value)
    return text if len(text) <= 40 else f'{text[:37]}... ({type(value).__name__})'


def check_number(source, key, value, *, positive=False, nonneg=False,
                 low: float | None = None, high: float | None = None,
                 error: type = TaskSpecError) -> float:
    """A finite number (not a bool), > 0 if ``positive``, >= 0 if ``nonneg``, within
    ``[low, high]`` when given."""
    try:
        ok = not isinstance(value, bool) and isinstance(value, (int, float)) \
            and math.isfinite(value)
    except OverflowError:          # an integer too large for a float (hundreds of digits)
        ok = False
    if not ok:
        raise spec_error(source, key, f'must be a finite number, not {short(value)}', error)
    if positive and value <= 0:
        raise spec_error(source, key, f'must be > 0, not {value!r}', error)
    if nonneg and value < 0:
        raise spec_error(source, key, f'must be >= 0, not {value!r}', error)
    if low is not None and value < low:
        raise spec_error(source, key, f'must be >= {low:g}, not {value!r}', error)
    if high is not None and value > high:
        raise spec_error(source, key, f'must be <= {high:g}, not {value!r}', error)
    return float(value)


def check_integer(source, key, value, *, minimum: int = 1, maximum: int | None = None,
                  error: type = TaskSpecError) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum \
            or (maximum is not None and value > maximum):
        bounds = f'>= {minimum}' if maximum is None else f'in [{minimum}, {maximum}]'
        raise spec_error(source, key, f'must be an integer {bounds}, not {short(value)}', error)
    return value


def check_mapping(source, key, value, *, error: type = TaskSpecError) -> dict:
    if not isinstance(value, dict):
        raise spec_error(source, key, f'must be a mapping, not {type(value).__name__} '
                                      f'{short(value)}', error)
    return value


def check_known_keys(source, prefix: str, mapping, known: Sequence[str], *,
                     error: type = TaskSpecError) -> None:
    """Every key of ``mapping`` is one of ``known`` (the error names the first that is not,
    as ``prefix + key``)."""
    unknown = [k for k in mapping if k not in known]
    if unknown:
        raise spec_error(source, f'{prefix}{unknown[0]}', f'unknown key (known: {", ".join(known)})',
                         error)


def check_relative(source, key, name, *, error: type = TaskSpecError) -> str:
    """A valid relative ROS topic name (the rules are in :mod:`.ros_names`), so that
    remapping and namespaces work."""
    problem = relative_topic_problem(name)
    if problem:
        raise spec_error(source, key, problem, error)
    return name


def check_name(source, key, name, names: Iterable[str], what: str, *,
               error: type = TaskSpecError) -> int:
    """The index of ``name`` in ``names`` (a ``what`` name: state, action, phase ...)."""
    names = list(names)
    if name not in names:
        raise spec_error(source, key, f'{name!r} is not a {what} name ({", ".join(names)})', error)
    return names.index(name)
