"""Segmentation scores against ground-truth labels: strict and tolerant accuracy under a
one-to-one (Hungarian) or a many-to-one (majority) mapping of learned phases to labels, and
the confusion counts.  Pure numpy/scipy.

Labels are per transition (phase rho_t of s_t -> s_{t+1}); a label < 0 means "no label" and
the step is left out of every score (a side file that does not cover a step).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ['confusion', 'hungarian_mapping', 'majority_mapping', 'segmentation_scores',
           'tolerant_accuracy']


def confusion(true: np.ndarray, pred: np.ndarray, n_pred: int, n_true: int) -> np.ndarray:
    """(n_pred, n_true) counts of learned phase k at steps labelled j (unlabelled left out)."""
    true, pred = np.asarray(true, dtype=np.int64), np.asarray(pred, dtype=np.int64)
    keep = true >= 0
    C = np.zeros((n_pred, n_true), dtype=np.int64)
    np.add.at(C, (pred[keep], true[keep]), 1)
    return C


def hungarian_mapping(C: np.ndarray) -> np.ndarray:
    """(n_pred,) label of each learned phase under the best one-to-one matching of the
    confusion ``C``; -1 for a phase left unmatched (more phases than labels)."""
    from scipy.optimize import linear_sum_assignment
    rows, cols = linear_sum_assignment(-C)
    out = np.full(C.shape[0], -1, dtype=np.int64)
    out[rows] = cols
    return out


def majority_mapping(C: np.ndarray) -> np.ndarray:
    """(n_pred,) the label most of each learned phase's steps carry (many-to-one: two phases
    may map to one label); -1 for a phase that holds no labelled step."""
    out = np.argmax(C, axis=1).astype(np.int64)
    out[C.sum(axis=1) == 0] = -1
    return out


def tolerant_accuracy(true_paths: Sequence, pred_paths: Sequence, permutation,
                      tolerance: int = 1) -> float:
    """Share of labelled steps whose mapped predicted phase equals the true phase at that
    step or at a step at most ``tolerance`` away within the same episode (a boundary placed
    one step early or late counts as right; a wrong phase in the middle of a segment does
    not).  ``permutation`` maps predicted to true labels (from the strict matching, not
    re-optimized)."""
    hits, total = 0, 0
    perm = np.asarray(permutation)
    for true, pred in zip(true_paths, pred_paths):
        true = np.asarray(true)
        mapped = perm[np.asarray(pred)]
        T = len(true)
        for t in range(T):
            if true[t] < 0:
                continue
            window = true[max(0, t - tolerance):min(T, t + tolerance + 1)]
            hits += bool(np.any(window == mapped[t]))
            total += 1
    return hits / total if total else float('nan')


def _strict(true: np.ndarray, pred: np.ndarray, mapping: np.ndarray) -> float:
    keep = true >= 0
    return float(np.mean(mapping[pred[keep]] == true[keep])) if keep.any() else float('nan')


def segmentation_scores(true_paths: Sequence, pred_paths: Sequence, n_phases: int,
                        n_labels: int | None = None) -> dict:
    """Strict and ±1-step accuracy under the one-to-one and the many-to-one mapping.

    ``true_paths`` / ``pred_paths``: per-episode label / phase arrays of equal lengths.
    Returns ``{'one_to_one': {strict, tolerant, mapping}, 'many_to_one': {...},
    'confusion': (K, L) list, 'labelled_steps', 'steps'}``.
    """
    true = np.concatenate([np.asarray(t, dtype=np.int64) for t in true_paths])
    pred = np.concatenate([np.asarray(p, dtype=np.int64) for p in pred_paths])
    if true.shape != pred.shape:
        raise ValueError(f'segmentation_scores: {true.size} labels but {pred.size} phases')
    L = int(max(n_labels or 0, true.max() + 1 if true.size else 0))
    C = confusion(true, pred, n_phases, max(L, 1))
    out = {'confusion': C.tolist(), 'labelled_steps': int((true >= 0).sum()),
           'steps': int(true.size)}
    for name, mapping in (('one_to_one', hungarian_mapping(C)),
                          ('many_to_one', majority_mapping(C))):
        out[name] = {'strict': _strict(true, pred, mapping),
                     'tolerant': float(tolerant_accuracy(true_paths, pred_paths, mapping, 1)),
                     'mapping': mapping.tolist()}
    return out
