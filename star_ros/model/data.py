"""Trajectory validation and the packed (length-sorted, time-major) sample layout.

A trajectory with T transitions is ``states (T+1, n)``, ``actions (T, m)``; sample t of it is
the transition ``(s_t, a_t) -> s_{t+1}`` governed by phase rho_t.

Packing: sequences are sorted by length (longest first, stable); the samples of time step t
of all sequences still alive at t form one contiguous block ``rows[offsets[t] : offsets[t] +
batch_sizes[t]]`` (rank order within the block).  Everything that is per-sample
(emissions, transition probabilities, posteriors, the M-step) works on the concatenated
``(N, ...)`` arrays, and the time recursions touch only the alive prefix of each block:
no padding to the longest sequence.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, List, Sequence, Tuple

import numpy as np

__all__ = ['TrajectoryError', 'as_trajectory', 'as_trajectories', 'PackedBatch', 'pack']


class TrajectoryError(ValueError):
    """Malformed trajectory input; the message names the trajectory index."""


def is_single(obj: Any) -> bool:
    if hasattr(obj, 'states') and hasattr(obj, 'actions'):
        return True
    if isinstance(obj, tuple) and len(obj) == 2:
        s, a = obj
        return isinstance(s, np.ndarray) and np.ndim(s) == 2 and np.ndim(a) in (1, 2) \
            and not isinstance(a, tuple)
    return False


def as_trajectory(obj: Any, index: int = 0, n_state: int | None = None,
                  n_action: int | None = None) -> Tuple[np.ndarray, np.ndarray]:
    """Validate one trajectory -> (states (T+1, n) float, actions (T, m) float)."""
    where = f'trajectory {index}'
    try:
        if hasattr(obj, 'states') and hasattr(obj, 'actions'):
            states, actions = obj.states, obj.actions
        else:
            states, actions = obj
    except (TypeError, ValueError):
        raise TrajectoryError(
            f'{where}: expected a (states, actions) pair or an object with .states/.actions, '
            f'got {type(obj).__name__}') from None
    try:
        states = np.array(states, dtype=float)
        actions = np.array(actions, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f'{where}: states/actions are not numeric arrays ({exc})') from None
    if states.ndim != 2:
        raise TrajectoryError(f'{where}: states must have shape (T+1, n), got {states.shape}')
    if actions.ndim == 1 and states.shape[0] - 1 == actions.shape[0] and (n_action in (None, 1)):
        actions = actions[:, None]
    if actions.ndim != 2:
        raise TrajectoryError(f'{where}: actions must have shape (T, m), got {actions.shape}')
    T = actions.shape[0]
    if T < 1:
        raise TrajectoryError(f'{where}: needs at least one transition (2 states, 1 action)')
    if states.shape[0] != T + 1:
        raise TrajectoryError(
            f'{where}: {states.shape[0]} states but {T} actions; need T+1 states for T actions')
    if n_state is not None and states.shape[1] != n_state:
        raise TrajectoryError(f'{where}: states have {states.shape[1]} dims, model expects {n_state}')
    if n_action is not None and actions.shape[1] != n_action:
        raise TrajectoryError(f'{where}: actions have {actions.shape[1]} dims, model expects {n_action}')
    for name, arr in (('states', states), ('actions', actions)):
        bad = ~np.isfinite(arr)
        if bad.any():
            rows = np.flatnonzero(bad.any(axis=1))
            raise TrajectoryError(
                f'{where}: {name} contain NaN or inf at row(s) {rows[:10].tolist()}'
                + (' ...' if rows.size > 10 else ''))
    return states, actions


def as_trajectories(trajs: Any, n_state: int | None = None,
                    n_action: int | None = None) -> List[Tuple[np.ndarray, np.ndarray]]:
    """Validate a list of trajectories (a single trajectory is accepted too)."""
    if is_single(trajs):
        trajs = [trajs]
    if isinstance(trajs, np.ndarray) or not isinstance(trajs, Iterable):
        raise TrajectoryError('expected a list of trajectories ((states, actions) pairs)')
    out = []
    for i, tr in enumerate(trajs):
        s, a = as_trajectory(tr, i, n_state, n_action)
        if n_state is None:
            n_state = s.shape[1]
        if n_action is None:
            n_action = a.shape[1]
        out.append((s, a))
    if not out:
        raise TrajectoryError('no trajectories given')
    return out


@dataclass
class PackedBatch:
    """Samples of many trajectories in the packed layout (see module docstring)."""

    lengths: np.ndarray        # (S,) transitions per trajectory, input order
    order: np.ndarray          # (S,) input index of the r-th longest trajectory
    rank: np.ndarray           # (S,) rank of input trajectory i
    batch_sizes: np.ndarray    # (Tmax,) trajectories alive at step t
    offsets: np.ndarray        # (Tmax+1,) first row of block t
    states: np.ndarray         # (N, n)  s_t
    actions: np.ndarray        # (N, m)  a_t
    next_states: np.ndarray    # (N, n)  s_{t+1}
    prev_index: np.ndarray     # (N - S,) row of the predecessor of rows S..N-1

    @property
    def n_seq(self) -> int:
        return self.lengths.shape[0]

    @property
    def n_samples(self) -> int:
        return self.states.shape[0]

    @property
    def max_len(self) -> int:
        return self.batch_sizes.shape[0]

    def rows_of(self, i: int) -> np.ndarray:
        """Packed rows of input trajectory i, in time order."""
        return self.offsets[:self.lengths[i]] + self.rank[i]

    def unpack(self, arr: np.ndarray) -> list:
        """Split a packed (N, ...) array into per-trajectory arrays (input order)."""
        return [arr[self.rows_of(i)] for i in range(self.n_seq)]

    def time_index(self) -> np.ndarray:
        """(N,) time step t of every row."""
        return np.repeat(np.arange(self.max_len), self.batch_sizes)

    def rank_index(self) -> np.ndarray:
        """(N,) packed rank (index into ``order``) of the trajectory every row belongs to."""
        return np.arange(self.n_samples) - np.repeat(self.offsets[:-1], self.batch_sizes)


def pack(trajs: Sequence[Tuple[np.ndarray, np.ndarray]]) -> PackedBatch:
    """Pack validated trajectories (see :func:`as_trajectories`)."""
    lengths = np.array([a.shape[0] for _, a in trajs], dtype=np.int64)
    order = np.argsort(-lengths, kind='stable')
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    Tmax = int(lengths.max())
    # batch_sizes[t] = #{i : len_i > t}
    asc = np.sort(lengths)
    batch_sizes = lengths.size - np.searchsorted(asc, np.arange(Tmax), side='right')
    offsets = np.zeros(Tmax + 1, dtype=np.int64)
    np.cumsum(batch_sizes, out=offsets[1:])
    N = int(offsets[-1])
    n, m = trajs[0][0].shape[1], trajs[0][1].shape[1]
    S_all = np.concatenate([s[:-1] for s, _ in trajs])
    Sn_all = np.concatenate([s[1:] for s, _ in trajs])
    A_all = np.concatenate([a for _, a in trajs])
    # destination row of each (input-order, time-order) sample
    starts = np.zeros(len(trajs) + 1, dtype=np.int64)
    np.cumsum(lengths, out=starts[1:])
    t_idx = np.arange(N) - np.repeat(starts[:-1], lengths)
    r_idx = np.repeat(rank, lengths)
    dest = offsets[t_idx] + r_idx
    states = np.empty((N, n)); states[dest] = S_all
    next_states = np.empty((N, n)); next_states[dest] = Sn_all
    actions = np.empty((N, m)); actions[dest] = A_all
    # row offsets[t] + r follows offsets[t-1] + r, batch_sizes[t-1] rows earlier
    S = lengths.size
    prev_index = np.arange(S, N) - np.repeat(batch_sizes[:-1], batch_sizes[1:])
    return PackedBatch(lengths, order, rank, batch_sizes.astype(np.int64), offsets, states,
                       actions, next_states, prev_index.astype(np.int64))
