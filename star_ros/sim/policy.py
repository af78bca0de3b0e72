"""Exploration policies: the paper's exploratory actions, used when no controller is connected.

Push (Section IV-A): the same action at every step, the desired hand position advances 1 cm
along the push line.  Mill (Section IV-B): grasp-twist-release episodes of varying length and
grip, as a demonstrator would do them.  The mill policy is reactive on *observed* quantities
only (the synergy torque of the state vector, like a demonstrator feeling the grip), never on
the ground truth: close until the fingers feel contact, optionally twist with a light touch
(the cap does not turn), close to a randomized grip torque, twist, release, open.
"""
from __future__ import annotations

import numpy as np

# transitions per episode at the most: push episodes have exactly this many, mill episodes
# end when the hand has released the cap
DEFAULT_MAX_STEPS = {'push': 30, 'mill': 80}
ZERO_ACTION = (0.0, 0.0)     # the command after the last state of an episode: the robot holds


class PushPolicy:
    def __init__(self, rng: np.random.Generator, n_steps: int = 30, step=0.01):
        self.n_steps = n_steps
        self.step = step

    def __call__(self, k: int, obs_state: dict) -> tuple[float, float] | None:
        if k >= self.n_steps:
            return None
        return (self.step, 0.0)


class MillPolicy:
    """Scripted grasp-twist-release on observed ``synergy``, ``synergy_desired``,
    ``synergy_torque`` (the state variables of config/mill.yaml)."""

    CONTACT_TORQUE = 0.05     # N m on the eigengrasp: the fingers feel the cap
    MAX_SYNERGY = 5.0         # rad: never squeeze beyond (finger joint limits)

    def __init__(self, rng: np.random.Generator, max_steps: int = 80):
        self.rng = rng
        self.max_steps = max_steps
        self.stage = 'open_twist'
        self.n_open_twist = int(rng.integers(0, 3))
        self.do_contact_twist = bool(rng.random() < 0.6)
        self.touch_grip = float(rng.uniform(0.09, 0.14))
        self.n_contact_twist = int(rng.integers(2, 4))
        self.grip = float(rng.uniform(1.0, 1.3))
        self.n_twist = int(rng.integers(3, 8))
        self.twist_dir = float(rng.choice([-1.0, 1.0]))
        self.n_tail = int(rng.integers(1, 3))
        self.count = 0
        self.sigma_touch = None     # measured synergy when the fingers first felt the cap

    def _twist(self):
        return self.twist_dir * float(self.rng.uniform(0.08, 0.14))

    def __call__(self, k: int, obs: dict) -> tuple[float, float] | None:
        if k >= self.max_steps:
            return None
        tau = float(obs['synergy_torque'])
        rng = self.rng
        while True:
            st = self.stage
            if st == 'open_twist':
                if self.count < self.n_open_twist:
                    self.count += 1
                    return (0.0, float(rng.choice([-1, 1])) * float(rng.uniform(0.05, 0.12)))
                self.stage, self.count = 'approach', 0
            elif st == 'approach':
                if tau < self.CONTACT_TORQUE:
                    return (float(rng.uniform(0.15, 0.25)), 0.0)
                self.sigma_touch = float(obs['synergy'])
                self.stage = 'touch' if self.do_contact_twist else 'close'
            elif st == 'touch':
                # a light touch: torque between contact and touch_grip (loosen if overshot)
                if tau > self.touch_grip:
                    return (-0.05, 0.0)
                if tau < self.CONTACT_TORQUE:
                    return (0.04, 0.0)
                self.stage, self.count = 'touch_twist', 0
            elif st == 'touch_twist':
                if self.count < self.n_contact_twist and tau < 1.3 * self.touch_grip:
                    self.count += 1
                    return (0.0, self._twist())
                self.stage = 'close'
            elif st == 'close':
                if tau < self.grip and obs['synergy_desired'] < self.MAX_SYNERGY:
                    return (float(rng.uniform(0.18, 0.25)), 0.0)
                self.stage, self.count = 'twist', 0
            elif st == 'twist':
                if self.count < self.n_twist:
                    self.count += 1
                    return (0.0, self._twist())
                self.stage = 'release'
            elif st == 'release':
                if tau > 0.02:
                    return (-float(rng.uniform(0.2, 0.28)), 0.0)
                self.stage, self.count = 'tail', 0
            elif st == 'tail':
                # open until the fingers are clearly back where they first touched the cap
                if obs['synergy'] > self.sigma_touch - 0.3:
                    return (-0.3, 0.0)
                if self.count < self.n_tail:
                    self.count += 1
                    return (-0.3, 0.0)
                self.stage = 'done'
            else:
                return None


def make_policy(task: str, rng: np.random.Generator, n_steps: int | None = None):
    n_steps = n_steps or DEFAULT_MAX_STEPS[task]
    if task == 'push':
        return PushPolicy(rng, n_steps)
    return MillPolicy(rng, n_steps)
