"""Which EM start to keep: the best training objective, with near-equal objectives as ties.

EM stops when the objective gains less than ``tol`` per transition, so a start's final
objective is only determined to about ``tol * N`` (N transitions): two starts whose
objectives differ by less than that have reached what EM's own stopping rule cannot tell
apart, and floating-point noise (another BLAS kernel, FMA or not, thread count) can reorder
them.  Keeping the plain maximum lets that noise decide; here every start within the
tolerance of the best is a tie, and the tie goes to the first such start in the given order
(the lowest restart index, direct starts before remedied ones), a rule no rounding noise
can flip unless an objective sits within noise of the tolerance boundary itself.

Rounding the objectives before comparing them is not the same: two values 1e-9 apart still
round differently when they straddle a rounding boundary, so rounding moves the knife edge
without removing it.
"""
from __future__ import annotations

from typing import Sequence

__all__ = ['tie_tolerance', 'best_start']


def tie_tolerance(model) -> float:
    """Objective differences at or below this are ties: EM's stopping gain, ``tol * N``."""
    summary = model.training_summary_
    return float(model.tol) * float(summary['n_transitions'])


def best_start(models: Sequence, tolerance: float | None = None) -> int:
    """Index of the start to keep: the first whose training objective is within
    ``tolerance`` (default :func:`tie_tolerance` of the best) of the largest."""
    if not models:
        raise ValueError('best_start: no fitted starts')
    objectives = [float(m.training_summary_['objective']) for m in models]
    best = max(objectives)
    tol = tie_tolerance(models[0]) if tolerance is None else float(tolerance)
    return next(i for i, v in enumerate(objectives) if v >= best - tol)
