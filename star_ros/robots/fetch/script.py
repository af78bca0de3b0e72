"""A scripted pushing controller for the Fetch arm: velocity commands towards waypoints.

Each episode pushes the block in a random direction: lift, move above a point behind the
block (free motion), descend to the block's height, push along the direction for a random
distance at a random speed (contact: the block slides on the table), hold, retreat upwards.
The command is a Cartesian velocity (m/s), saturated at the episode's speed; the arm is
position-controlled, so it tracks only part of each command (the tracking gain depends on the
arm's configuration).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .sim import CONTROL_DT

__all__ = ['PushPlan', 'plan_push', 'waypoint_velocity']

SAFE_Z = 0.50           # m: above the block (its top is at ~0.45 m)
BLOCK_HALF = 0.025      # m: the block's half size (FetchPush's object0)


@dataclass
class PushPlan:
    """The waypoints of one episode and the speed of each leg (m, m/s)."""
    direction: float                       # rad: push direction in the table plane
    waypoints: list = field(default_factory=list)    # [(xyz (3,), speed, hold steps)]


def plan_push(rng: np.random.Generator, block: np.ndarray, gripper: np.ndarray) -> PushPlan:
    """Waypoints for pushing ``block`` (3,) from ``gripper`` (3,) in a random direction."""
    th = float(rng.uniform(-np.pi, np.pi))
    d = np.array([np.cos(th), np.sin(th), 0.0])
    side = np.array([-d[1], d[0], 0.0])
    standoff = BLOCK_HALF + float(rng.uniform(0.03, 0.06))    # free approach before contact
    lateral = float(rng.uniform(-0.01, 0.01))                  # off-centre pushes turn the block
    start = block - standoff * d + lateral * side
    push_z = block[2] - float(rng.uniform(0.0, 0.008))
    travel = standoff - BLOCK_HALF + float(rng.uniform(0.04, 0.12))
    v_free = float(rng.uniform(0.15, 0.35))
    v_push = float(rng.uniform(0.05, 0.2))
    plan = PushPlan(th)
    plan.waypoints = [
        (np.array([gripper[0], gripper[1], SAFE_Z]), v_free, 0),
        (np.array([start[0], start[1], SAFE_Z]), v_free, 0),
        (np.array([start[0], start[1], push_z]), v_free, int(rng.integers(0, 4))),
        (np.array([start[0], start[1], push_z]) + travel * d, v_push, int(rng.integers(2, 8))),
        (np.array([start[0], start[1], push_z]) + travel * d + np.array([0, 0, 0.08]), v_free, 0),
    ]
    return plan


def waypoint_velocity(target: np.ndarray, position: np.ndarray, speed: float) -> np.ndarray:
    """(3,) m/s: the velocity that would reach ``target`` in one step, saturated at ``speed``."""
    v = (np.asarray(target) - np.asarray(position)) / CONTROL_DT
    norm = float(np.linalg.norm(v))
    return v if norm <= speed else v * (speed / norm)
