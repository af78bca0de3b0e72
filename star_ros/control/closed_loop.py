"""Closed-loop episodes against the headless simulator (star_ros.sim, no ROS).

The simulated sensors go through the same path as live: the simulator's messages (rosbags
message classes, the fields rclpy would carry) into the controller's state assembler, so the
states the planner sees are the ones the controller node would see.  Each episode reports the
final goal error, success, the steps until the goal was reached for good, and the violations
of the control spec's per-phase constraints under the simulator's *true* phases.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .controller import PhaseController, state_assembler
from .spec import ControlSpec

__all__ = ['EpisodeOutcome', 'run_episode', 'count_violations']


@dataclass
class EpisodeOutcome:
    controller: str
    episode: int
    goal: np.ndarray                  # absolute goal of the goal dimensions
    states: np.ndarray                # (T+1, n)
    actions: np.ndarray               # (T, m)
    true_phases: np.ndarray           # (T,)
    final_error: float                # max over goal dims of |s_T - goal|
    success: bool
    steps_to_goal: int | None         # first k from which the goal stays reached (None: never)
    violations: dict                  # constraint name -> transitions violating it (true phase)
    plan_phase: list = field(default_factory=list)    # per step: plan's phase probabilities[0]
    plan_ms: list = field(default_factory=list)       # per step planning time (ms)

    @property
    def total_violations(self) -> int:
        return int(sum(self.violations.values()))


def count_violations(control: ControlSpec, states, actions, phases) -> dict:
    """Constraint name -> number of transitions t whose true phase is one of the constraint's
    and whose (s_{t+1}, a_t) violate it."""
    states, actions = np.asarray(states), np.asarray(actions)
    phases = np.asarray(phases, dtype=int)
    out = {}
    for con in control.constraints:
        v = con.violation(states[1:len(phases) + 1], actions[:len(phases)])
        out[con.name] = int(np.sum((v > 0) & np.isin(phases, con.phases)))
    return out


def _observe_state(task, asm, factory, stamp_ns):
    from star_ros.sim.dataset import wrist_wrench
    obs = task.observe()
    step = None
    for topic, msg in factory.state_messages(stamp_ns, obs, wrist_wrench(task)):
        out = asm.push(topic, 0, msg)
        if out:
            step = out[-1]
    if step is None:
        raise RuntimeError(f'the state assembler gave no step at {stamp_ns} '
                           f'(dropped: {dict(asm.dropped_steps)}, skipped: {dict(asm.skipped)})')
    return obs, step


def run_episode(task_name: str, spec, control: ControlSpec, seed: int, index: int,
                goal_value, controller: PhaseController | None = None,
                max_steps: int = 30, name: str = '') -> EpisodeOutcome:
    """One held-out episode of ``max_steps`` transitions: ``controller`` (a PhaseController)
    or, when None, the simulator's scripted exploration policy (holding still, the zero
    action, once its script has ended).  ``goal_value``: the goal message's values
    (offsets from the episode's first state when the control spec's goal is relative)."""
    from star_ros.sim.dataset import FIRST_STAMP_NS, STEP_NS, episode_rng, get_task, policy_view
    from star_ros.sim.messages import MessageFactory
    from star_ros.sim.policy import make_policy

    task = get_task(task_name)
    rng = episode_rng(seed, index)
    task.reset(rng)
    policy = make_policy(task_name, rng, max_steps) if controller is None else None
    factory = MessageFactory.rosbags()
    asm = state_assembler(spec)
    dims = list(control.goal_dims)
    goal_value = np.atleast_1d(np.asarray(goal_value, dtype=float))
    if controller is not None:
        controller.set_goal(goal_value)
    states, actions, phases, plan_phase, plan_ms = [], [], [], [], []
    goal, script_done = None, False
    for k in range(max_steps + 1):
        obs, step = _observe_state(task, asm, factory, FIRST_STAMP_NS + k * STEP_NS)
        states.append(step.state)
        if goal is None:
            goal = (step.state[dims] + goal_value) if control.relative else goal_value
        if k == max_steps:
            break
        if controller is None:
            # after its script the policy holds still, so every controller's episode has
            # max_steps transitions (one denominator for the violations, one time for the error)
            action = None if script_done else policy(k, policy_view(task, obs))
            script_done = action is None
            action = np.zeros(spec.n_action) if action is None else np.asarray(action, dtype=float)
        else:
            t0 = time.perf_counter()
            dec = controller.step(step.state, new_episode=(k == 0))
            plan_ms.append(1e3 * (time.perf_counter() - t0))
            action = dec.action
            if dec.plan is not None:
                plan_phase.append(dec.plan.phase_probabilities[0].copy())
        res = task.apply(tuple(float(a) for a in action))
        actions.append(np.asarray(action, dtype=float))
        phases.append(int(res.phase))
    S = np.asarray(states)
    err = np.abs(S[:, dims] - goal)
    reached = np.all(err <= control.tolerance, axis=1)
    steps_to_goal = None
    if reached[-1]:
        not_reached = np.flatnonzero(~reached)
        steps_to_goal = int(not_reached[-1] + 1) if not_reached.size else 0
    A = np.asarray(actions).reshape(-1, spec.n_action)
    return EpisodeOutcome(name or ('scripted' if controller is None else 'mpc'), index, goal, S, A,
                          np.asarray(phases, dtype=int), float(err[-1].max()), bool(reached[-1]),
                          steps_to_goal, count_violations(control, S, A, phases),
                          plan_phase, plan_ms)
