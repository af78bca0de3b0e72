"""Dynamics per state group: which state dimensions switch with the phase and which do not.

A model's state often mixes what the phases are about (the object: at rest, sliding, lifted)
with what they are not (the robot's own tracking of its commands; a force sensor).  Giving
every phase its own model of the robot lets phases follow the controller (one phase per
tracking gain) instead of the contact.  A group declares, for some state dimensions:

``across_phases``
    ``switching`` (default): each phase has its own coefficients and covariance block;
    ``shared``: one model for all phases (the same rows of A, B, c and the same covariance
    block in every phase) -- its likelihood is the same under every phase, so it does not
    inform the segmentation, but forecasts still predict it;
    ``observed``: transition-only -- not predicted: A = I, B = 0, c = 0 on these rows and one
    covariance block shared by all phases (the pooled variance of their step changes), so
    their likelihood cancels in every posterior exactly as if they were not modelled.  They
    enter the transition features phi(s) (filtering and smoothing use them); forecasts hold
    their mean at the last observed value (samples: a random walk with that variance).
``dynamics``
    ``full`` ([A B c] learned on these rows) or ``b_only`` (A = I on these rows, [B c]
    learned); defaults to the model's ``dynamics``.

The covariance is block diagonal across groups (no correlation between the groups' noise).
Under that constraint the M-step splits into one weighted ridge regression per group (and per
phase for a switching group, pooled over the phases for a shared one): each is the exact
maximizer of its share of the expected complete-data log-likelihood plus prior, so EM stays
monotone (``test_dynamics_groups_*`` checks it against brute-force path enumeration).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ['DynamicsGroup', 'resolve_groups', 'solve_grouped', 'solve_rows', 'grouped_log_prior',
           'ACROSS_PHASES']

ACROSS_PHASES = ('switching', 'shared', 'observed')


@dataclass(frozen=True)
class DynamicsGroup:
    """Rows of the state (indices) and how they are modelled."""
    rows: tuple
    across: str = 'switching'
    mode: str = 'b_only'
    name: str = ''

    def columns(self, n: int, m: int, offset: bool) -> np.ndarray:
        """Regressor columns of [s, a, (1)] this group's rows use."""
        if self.across == 'observed':
            return np.zeros(0, dtype=np.int64)
        p = n + m + (1 if offset else 0)
        return np.arange(p) if self.mode == 'full' else np.arange(n, p)

    def to_dict(self, state_names=None) -> dict:
        rows = [state_names[i] for i in self.rows] if state_names else [int(i) for i in self.rows]
        return {'name': self.name, 'states': rows, 'across_phases': self.across,
                'dynamics': self.mode}


def _rows_of(entry, names: Sequence[str] | None, n: int, where: str) -> tuple:
    states = entry.get('states')
    if not isinstance(states, (list, tuple)) or not states:
        raise ValueError(f'{where}.states: a non-empty list of state names is required')
    rows = []
    for s in states:
        if isinstance(s, (int, np.integer)) and not isinstance(s, bool) and 0 <= int(s) < n:
            rows.append(int(s))
        elif names is not None and s in names:
            rows.append(list(names).index(s))
        else:
            raise ValueError(f'{where}.states: unknown state {s!r} (state names: {list(names or [])})')
    return tuple(rows)


def resolve_groups(groups: Sequence[Mapping[str, Any]] | None, n: int,
                   state_names: Sequence[str] | None, default_mode: str) -> tuple | None:
    """Groups as declared (``[{name, states, across_phases, dynamics}]``, states by name or
    index) -> DynamicsGroup covering every state row once (undeclared rows: one switching
    group with the model's dynamics).  ``None`` or ``[]`` -> ``None`` (no groups)."""
    if not groups:
        return None
    out, seen = [], {}
    for i, g in enumerate(groups):
        where = f'dynamics_groups[{i}]'
        if isinstance(g, DynamicsGroup):
            g = g.to_dict()
        if not isinstance(g, Mapping):
            raise ValueError(f'{where}: expected a mapping with states, across_phases, dynamics')
        unknown = set(g) - {'name', 'states', 'across_phases', 'dynamics'}
        if unknown:
            raise ValueError(f'{where}: unknown key(s) {sorted(unknown)}')
        across = g.get('across_phases', 'switching')
        if across not in ACROSS_PHASES:
            raise ValueError(f'{where}.across_phases: must be one of {ACROSS_PHASES}, not {across!r}')
        mode = g.get('dynamics', default_mode)
        if mode not in ('full', 'b_only'):
            raise ValueError(f"{where}.dynamics: must be 'full' or 'b_only', not {mode!r}")
        rows = _rows_of(g, state_names, n, where)
        for r in rows:
            if r in seen:
                raise ValueError(f'{where}.states: state {r} is already in dynamics_groups[{seen[r]}]')
            seen[r] = i
        out.append(DynamicsGroup(rows, across, mode, str(g.get('name', f'group{i}'))))
    rest = tuple(r for r in range(n) if r not in seen)
    if rest:
        out.append(DynamicsGroup(rest, 'switching', default_mode, 'rest'))
    return tuple(out)


# ---------------------------------------------------------------------------- M-step
def solve_grouped(groups, M: np.ndarray, wsum: np.ndarray, n: int, m: int, dd, offset: bool,
                  floor_cov):
    """(D (K, n, p), Sigma (K, n, n)) group by group from the per-phase moments ``M`` (K,
    p+n, p+n) of [X, Y]: a switching group's rows from each phase's moments, a shared or
    observed group's from the moments pooled over the phases (the same result in every
    phase).  ``floor_cov(C, floor)`` floors a covariance block."""
    K, p = M.shape[0], dd.X.shape[1]
    D = np.zeros((K, n, p))
    Sig = np.zeros((K, n, n))
    pooled = None
    for g in groups:
        rows = np.asarray(g.rows)
        cols = g.columns(n, m, offset)
        if g.across == 'switching':
            fits = [solve_rows(M[k], float(wsum[k]), dd, rows, cols, floor_cov) for k in range(K)]
        else:
            if pooled is None:
                pooled = (M.sum(0), float(wsum.sum()))
            fits = [solve_rows(pooled[0], pooled[1], dd, rows, cols, floor_cov)] * K
        for k, (Dg, Sg) in enumerate(fits):
            D[k][np.ix_(rows, cols)] = Dg
            Sig[k][np.ix_(rows, rows)] = Sg
    return D, Sig


def solve_rows(M: np.ndarray, wsum: float, dd, rows, cols, floor_cov):
    """(D (r, c), Sigma (r, r)): the ridge regression of target rows ``rows`` on regressor
    columns ``cols`` from the weighted moments M (no columns: no regression, the covariance
    of the targets about 0), with the columns scaled to unit root mean square as in
    ``GaussianDynamics.solve_moments``."""
    p = dd.X.shape[1]
    y = p + np.asarray(rows)
    Syy = M[np.ix_(y, y)]
    if len(cols) == 0:
        D = np.zeros((len(rows), 0))
        C = Syy / max(wsum, 1e-300)
    else:
        sc = dd.x_scale[cols]
        Sxx = M[np.ix_(cols, cols)] / np.outer(sc, sc)
        Sxx[np.diag_indices(len(cols))] += dd.ridge[cols] / (sc * sc)
        Syx = M[np.ix_(y, cols)]
        try:
            from scipy.linalg import cho_factor, cho_solve
            D = cho_solve(cho_factor(Sxx), (Syx / sc).T).T / sc
        except np.linalg.LinAlgError:
            D = np.linalg.lstsq(Sxx, (Syx / sc).T, rcond=None)[0].T / sc
        C = (Syy - D @ Syx.T) / max(wsum, 1e-300)
    return D, floor_cov(0.5 * (C + C.T), dd.floor[np.asarray(rows)])


def grouped_log_prior(groups, D: np.ndarray, Sigma: np.ndarray, ridge: np.ndarray) -> float:
    """The matrix-normal ridge prior group by group: per phase for a switching group, once
    for a shared one (its coefficients are one set), none for an observed one."""
    tot = 0.0
    for g in groups:
        if g.across == 'observed':
            continue
        rows = np.asarray(g.rows)
        for k in range(D.shape[0] if g.across == 'switching' else 1):
            Dg = D[k][rows]
            S = Sigma[k][np.ix_(rows, rows)]
            tot += -0.5 * float(np.trace(np.linalg.solve(S, (Dg * ridge) @ Dg.T)))
    return tot
