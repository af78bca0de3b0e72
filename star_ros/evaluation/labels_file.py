"""Ground-truth phases from a side file keyed by stamp, matched to the assembled steps.

Formats (the header / keys are required as written)::

    stamp_ns,phase            # CSV: one label a line; phase an integer >= 0 or a name
    1700000000000000000,free
    1700000000040000000,1

    [{"stamp_ns": 1700000000000000000, "phase": "free"}, ...]      # JSON: a list

A name is the label of its position in the task spec's ``model.phase_names`` when it is
there; names the spec does not list take the next free numbers in the order they first
appear.  How a label is matched to a step (transition t of an episode, at its step stamp
``stamps[t]``):

* ``nearest`` (one label per step, e.g. written by the simulator at every step): the label
  whose stamp is nearest the step's, if within the tolerance (the spec's
  ``step.tolerance``, or half the episode's median step interval when that is larger);
* ``in-force`` (a change-point file: a label holds until the next one): the latest label
  stamped at or before the step.

A step that gets no label is unlabelled (-1) and left out of every score.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ['LabelTable', 'LabelsFileError', 'MATCH_RULES', 'labels_at_steps', 'read_labels_file']

MATCH_RULES = ('nearest', 'in-force')


class LabelsFileError(ValueError):
    """A labels file that cannot be read; the message names the file and the line."""


@dataclass(frozen=True)
class LabelTable:
    stamps_ns: np.ndarray      # (L,) int64, increasing
    values: np.ndarray         # (L,) int64 label numbers
    names: list                # label number -> name (the spec's, then the file's new ones)
    source: str


def _rows(path: Path) -> list[tuple[str, object, object]]:
    """(where, stamp, phase) of every entry of a CSV or JSON file."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise LabelsFileError(f'{path}: cannot read labels file ({exc.strerror or exc})') from None
    if path.suffix.lower() == '.json':
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LabelsFileError(f'{path}: not valid JSON ({exc.msg}, line {exc.lineno})') from None
        if not isinstance(data, list):
            raise LabelsFileError(f'{path}: expected a JSON list of {{"stamp_ns", "phase"}} '
                                  f'objects, not {type(data).__name__}')
        out = []
        for i, item in enumerate(data):
            if not isinstance(item, dict) or 'stamp_ns' not in item or 'phase' not in item:
                raise LabelsFileError(f'{path}: entry {i}: expected {{"stamp_ns": ..., '
                                      f'"phase": ...}}, not {item!r:.80}')
            out.append((f'entry {i}', item['stamp_ns'], item['phase']))
        return out
    reader = csv.reader(text.splitlines())
    header = [h.strip() for h in next(reader, [])]
    if 'stamp_ns' not in header or 'phase' not in header:
        raise LabelsFileError(f'{path}: line 1: the CSV header must name the columns stamp_ns '
                              f'and phase, not {",".join(header) or "(empty)"}')
    si, pi = header.index('stamp_ns'), header.index('phase')
    out = []
    for n, row in enumerate(reader, start=2):
        if not row or not ''.join(row).strip():
            continue
        if len(row) <= max(si, pi):
            raise LabelsFileError(f'{path}: line {n}: {len(row)} columns, header has {len(header)}')
        out.append((f'line {n}', row[si].strip(), row[pi].strip()))
    return out


def _stamp(path, where, value) -> int:
    try:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        st = int(value)
    except (TypeError, ValueError):
        raise LabelsFileError(f'{path}: {where}: stamp_ns must be an integer (ns), '
                              f'not {value!r}') from None
    if st <= 0:
        raise LabelsFileError(f'{path}: {where}: stamp_ns must be > 0, not {st}')
    return st


def _phase(path, where, value, names: list) -> int:
    if isinstance(value, str) and value.lstrip('-').isdigit():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, str)) or value == '':
        raise LabelsFileError(f'{path}: {where}: phase must be an integer >= 0 or a name, '
                              f'not {value!r}')
    if isinstance(value, int):
        if value < 0:
            raise LabelsFileError(f'{path}: {where}: phase must be >= 0, not {value}')
        while len(names) <= value:
            names.append(f'label_{len(names)}')
        return value
    if value not in names:
        names.append(value)
    return names.index(value)


def read_labels_file(path: str | Path, names: Sequence[str] | None = None) -> LabelTable:
    """The labels of a CSV / JSON file; ``names``: the spec's phase names (label order)."""
    path = Path(path)
    known = list(names or [])
    entries = [(_stamp(path, w, s), _phase(path, w, p, known), w) for w, s, p in _rows(path)]
    if not entries:
        raise LabelsFileError(f'{path}: no labels')
    entries.sort(key=lambda e: e[0])
    for (s0, v0, _), (s1, v1, w1) in zip(entries, entries[1:]):
        if s0 == s1 and v0 != v1:
            raise LabelsFileError(f'{path}: {w1}: two labels ({v0}, {v1}) at stamp {s1}')
    return LabelTable(np.array([e[0] for e in entries], dtype=np.int64),
                      np.array([e[1] for e in entries], dtype=np.int64), known, str(path))


def labels_at_steps(table: LabelTable, step_stamps: np.ndarray, rule: str = 'nearest',
                    tolerance_ns: int = 0) -> np.ndarray:
    """(T,) label of each step stamp under ``rule`` (module docstring); -1 where none."""
    st = np.asarray(step_stamps, dtype=np.int64)
    out = np.full(st.shape, -1, dtype=np.int64)
    if st.size == 0:
        return out
    ls = table.stamps_ns
    if rule == 'in-force':
        i = np.searchsorted(ls, st, side='right') - 1
        ok = i >= 0
        out[ok] = table.values[i[ok]]
        return out
    if rule != 'nearest':
        raise ValueError(f'labels_at_steps: rule must be one of {", ".join(MATCH_RULES)}, '
                         f'not {rule!r}')
    tol = tolerance_ns
    if st.size > 1:
        tol = max(tol, int(np.median(np.diff(st))) // 2)
    j = np.clip(np.searchsorted(ls, st), 1, max(len(ls) - 1, 1))
    left, right = ls[j - 1], ls[np.minimum(j, len(ls) - 1)]
    pick = np.where(np.abs(right - st) < np.abs(st - left), np.minimum(j, len(ls) - 1), j - 1)
    ok = np.abs(ls[pick] - st) <= tol
    out[ok] = table.values[pick[ok]]
    return out
