"""The closed loop's brain, without ROS: filter the phase, plan, choose the action.

:class:`PhaseController` is fed one assembled state ``s_k`` per model step (from
:func:`state_assembler`: the task spec's own :class:`~star_ros.assembler.Assembler`, stepping on
the state topics because the action is what the controller is about to choose).  Per step it

1. gets the filter's phase prior for the next transition, ``p(rho_k | s_0..s_k, a_0..a_{k-1})``
   (``OnlineFilter.update``; the prior does not depend on ``a_k``),
2. plans from ``s_k`` with that prior (:class:`~star_ros.control.mpc.PhaseMPC`),
3. advances the filter with the chosen action ``a_k`` and returns it with the plan.

The controller node and the headless evaluation (star_ros.demo.control_study) both use it.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from star_ros.assembler import Assembler
from star_ros.model import OnlineFilter

from .mpc import PhaseMPC, Plan
from .spec import ControlSpec

__all__ = ['Decision', 'PhaseController', 'state_assembler', 'state_only_spec']


def state_only_spec(spec) -> dict:
    """The task spec's raw dict, stepping on its first state topic instead of the action.

    The controller publishes the action itself, so a step must be complete once the state's
    messages are in.  The action channels are replaced by a placeholder reading the first
    state channel (same topic, so no other message is awaited); the state channels, their
    projections, unwrapping, tolerance and episode gap are the spec's own.
    """
    raw = copy.deepcopy(spec.raw)
    first = dict(raw['state'][0])
    state_topics = {c['topic'] for c in raw['state']}
    raw['step'] = {k: v for k, v in raw['step'].items() if k != 'period'}
    raw['step']['trigger'] = first['topic']
    first['name'] = '__state_only_placeholder__'
    first.pop('unwrap', None)
    raw['action'] = [first]
    raw['topics'] = {t: v for t, v in raw['topics'].items() if t in state_topics}
    raw.pop('labels', None)
    raw.pop('control', None)
    return raw


def state_assembler(spec, max_pending: int = 8) -> Assembler:
    """An Assembler whose Steps carry the task's state ``s_k`` (their ``action`` is a
    placeholder)."""
    return Assembler(state_only_spec(spec), max_pending=max_pending)


@dataclass
class Decision:
    action: np.ndarray
    plan: Plan | None            # None when no goal is set (the robot holds)
    phase_prior: np.ndarray      # p(rho_k | ...), the plan's starting phase distribution
    phase_posterior: np.ndarray | None
    goal: np.ndarray | None


class PhaseController:
    def __init__(self, params, control: ControlSpec, **mpc_options):
        self.params, self.control = params, control
        self.mpc = PhaseMPC(params, control, **mpc_options)
        self.zero_action = np.clip(np.zeros(params.n_action), control.action_lo, control.action_hi)
        self.goal_message = None      # values as received (relative goals: offsets)
        self.online = OnlineFilter(self.params)
        self.fs = None
        self.start_state = None
        self.steps = 0

    def set_goal(self, values) -> None:
        """Goal values in the control spec's goal-dimension order (offsets if relative)."""
        v = np.asarray(values, dtype=float)
        if v.shape != (len(self.control.goal_dims),) or not np.all(np.isfinite(v)):
            raise ValueError(f'goal must be {len(self.control.goal_dims)} finite values, '
                             f'got {values!r}')
        self.goal_message = v

    def goal(self) -> np.ndarray | None:
        if self.goal_message is None:
            return None
        if self.control.relative:
            if self.start_state is None:
                return None
            return self.start_state[list(self.control.goal_dims)] + self.goal_message
        return self.goal_message

    def reset(self) -> None:
        self.fs = None

    def step(self, state, new_episode: bool = False) -> Decision:
        s = np.asarray(state, dtype=float)
        if self.fs is None or new_episode:
            self.fs = self.online.initial_state()
            self.start_state = s.copy()
            self.mpc.reset()
        probe = self.online.update(self.fs, s, self.zero_action)   # ValueError if bad
        prior = probe.phase_prior
        goal = self.goal()
        if goal is None:
            plan, action = None, self.zero_action
        else:
            plan = self.mpc.plan(s, prior, goal)
            action = plan.actions[0]
        res = self.online.update(self.fs, s, action)
        self.fs = res.state
        self.steps += 1
        return Decision(np.array(action, dtype=float), plan, prior, res.phase_posterior, goal)
