"""Phase-aware sampling MPC: the cross-entropy method over action sequences.

Every model step the planner draws ``samples`` action sequences of ``horizon`` steps around its
current mean (the control spec's nominal action at an episode's start, then the previous
plan shifted by one step), rolls the model's phase
mixture forward from the current state and the filter's phase prior (all sequences at once,
:class:`~star_ros.control.rollout.ModelRollout`), scores them, refits the mean and spread to
the best ``elite_fraction``, and after ``iterations`` rounds returns the best sequence seen;
its first action is sent.  Costs (all unitless):

* goal: ``weights . ((s_t[goal] - goal) / tolerance)^2`` for t = 1..H, the last state
  ``1 + terminal_weight`` times;
* action effort: ``action_weight * ((a - mid) / half_range)^2``; bounds are hard (clipping);
* per-phase constraints: ``weight * p(constraint's phases at t) * violation / bound``;
  the expected number of violations ``sum_t p(phases) [violation > 0]`` is reported;
* optional phase goal: ``weight * (1 - p(phase at t))`` (reach e.g. a firm grasp).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rollout import ModelRollout
from .spec import ControlSpec

__all__ = ['Plan', 'PhaseMPC']


@dataclass
class Plan:
    actions: np.ndarray               # (H, m); actions[0] is the command
    phase_probabilities: np.ndarray   # (H, K) along the plan (mixture rollout)
    state_means: np.ndarray           # (H, n) s_{k+1}..s_{k+H}
    cost: float
    expected_violations: float


class PhaseMPC:
    def __init__(self, params, control: ControlSpec, *, horizon: int | None = None,
                 samples: int | None = None, iterations: int | None = None,
                 elite_fraction: float = 0.1, rollout: str = 'mixture', particles: int = 4,
                 init_std: float = 0.5, min_std: float = 0.02, seed: int = 0):
        if rollout not in ('mixture', 'sampled'):
            raise ValueError(f"rollout must be 'mixture' or 'sampled', not {rollout!r}")
        if params.n_action != len(control.action_lo):
            raise ValueError(f'the model has {params.n_action} actions, the control spec '
                             f'{len(control.action_lo)}')
        self.params, self.control = params, control
        self.model = ModelRollout(params)
        pl = control.planner
        self.H = int(horizon or pl.get('horizon', 10))
        self.N = int(samples or pl.get('samples', 256))
        self.iterations = int(iterations or pl.get('iterations', 4))
        self.n_elite = max(2, int(round(elite_fraction * self.N)))
        self.mode, self.particles = rollout, max(1, int(particles))
        self.lo, self.hi = control.action_lo, control.action_hi
        self.mid, self.half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        self.init_std, self.min_std = init_std, min_std
        self.rng = np.random.default_rng(seed)
        w = np.ones(self.H)
        w[-1] += control.terminal_weight
        self.step_weights = w
        self.reset()

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self.warm = None

    # -- cost ----------------------------------------------------------------------------
    def cost(self, states, phases, actions, goal):
        """Per-sequence cost and expected violations: states (N, H+1, n), phases (N, H, K),
        actions (N, H, m), goal (g,)."""
        c = self.control
        err = (states[:, 1:, list(c.goal_dims)] - goal) / c.tolerance
        total = (err * err) @ c.weights @ self.step_weights
        if c.action_weight:
            u = np.divide(actions - self.mid, self.half, out=np.zeros_like(actions),
                          where=self.half > 0)
            total += c.action_weight * (u * u).sum(axis=(1, 2))
        expected = np.zeros(len(total))
        for con in c.constraints:
            p = phases[:, :, list(con.phases)].sum(axis=2)            # (N, H)
            v = con.violation(states[:, 1:], actions)
            total += con.weight * (p * v).sum(axis=1) / con.scale
            expected += (p * (v > 0)).sum(axis=1)
        if c.phase_goal is not None:
            total += c.phase_goal_weight * (1.0 - phases[:, :, c.phase_goal]).sum(axis=1)
        return total, expected

    def _evaluate(self, s0, b0, actions, goal):
        if self.mode == 'mixture':
            states, phases = self.model.mixture(s0, b0, actions)
            return self.cost(states, phases, actions, goal)
        P = self.particles
        rep = np.repeat(actions, P, axis=0)
        states, phases = self.model.sampled(s0, b0, rep, self.rng)
        total, expected = self.cost(states, phases, rep, goal)
        return total.reshape(-1, P).mean(1), expected.reshape(-1, P).mean(1)

    # -- planning ------------------------------------------------------------------------
    def plan(self, state, phase_prior, goal) -> Plan:
        s0 = np.asarray(state, dtype=float)
        b0 = np.asarray(phase_prior, dtype=float)
        goal = np.asarray(goal, dtype=float)
        H, m = self.H, len(self.lo)
        mean = (np.broadcast_to(self.control.nominal_action, (H, m)).copy() if self.warm is None
                else self.warm.copy())
        std = np.broadcast_to(self.init_std * self.half, (H, m)).copy()
        best_a, best_c = None, np.inf
        for _ in range(self.iterations):
            eps = self.rng.standard_normal((self.N, H, m))
            cand = np.clip(mean + std * eps, self.lo, self.hi)
            cand[0] = np.clip(mean, self.lo, self.hi)
            if best_a is not None:
                cand[1] = best_a
            total, _ = self._evaluate(s0, b0, cand, goal)
            total = np.where(np.isfinite(total), total, np.inf)
            order = np.argsort(total)
            if total[order[0]] < best_c:
                best_c, best_a = float(total[order[0]]), cand[order[0]].copy()
            elite = cand[order[:self.n_elite]]
            mean = elite.mean(axis=0)
            std = np.maximum(elite.std(axis=0), self.min_std * self.half)
        if best_a is None:       # every rollout was non-finite: hold still
            best_a = np.broadcast_to(np.clip(0.0, self.lo, self.hi), (H, m)).copy()
        self.warm = np.concatenate([best_a[1:], best_a[-1:]], axis=0)
        states, phases = self.model.mixture(s0, b0, best_a[None])
        total, expected = self.cost(states, phases, best_a[None], goal)
        return Plan(best_a, phases[0], states[0, 1:], float(total[0]), float(expected[0]))
