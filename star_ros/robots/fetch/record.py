"""Record scripted Fetch pushing episodes into rosbag2 bags, with ground-truth phases.

One bag per episode (``fetch_push_NNN``), topics (relative names, stored with a leading /):

==========================  ==============================  =========  ==========================
topic                       type                            rate       content
==========================  ==============================  =========  ==========================
``clock``                   rosgraph_msgs/msg/Clock         25 Hz      sim time
``joint_states``            sensor_msgs/msg/JointState      25 Hz      arm joints (rad, m; rad/s)
``gripper_pose``            geometry_msgs/msg/PoseStamped   25 Hz      grip site (forward kinematics)
``gripper_twist``           geometry_msgs/msg/TwistStamped  25 Hz      grip site velocity (measured)
``finger_wrench``           geometry_msgs/msg/WrenchStamped 25 Hz      contact force block -> gripper
``mocap/block_pose``        geometry_msgs/msg/PoseStamped   125 Hz     block marker, own clock phase
``cmd_vel``                 geometry_msgs/msg/TwistStamped  25 Hz      velocity command (trigger)
``true_phase``              std_msgs/msg/Int32              25 Hz      ground truth, one per step
==========================  ==============================  =========  ==========================

``finger_wrench`` is not a sensor of the simulated robot (FetchPush has none): it is the sum of
MuJoCo's contact forces between the block and the gripper bodies (both fingers and the gripper
link), in the world frame (frame_id ``world``), averaged over the 20 substeps of the control step
that ends at the stamp -- what an ideal force sensor at the wrist would read of the contact,
without the gripper's own weight.  Torques are left zero.

Ground truth of transition k (``t_k -> t_{k+1}``) from the physics: the block *moves* if its
marker moved more than ``MOVING_MM`` during the step: phase ``push``; else ``free`` (the block
at rest, whether touched or not).  The phase is the block's dynamic mode, what a model of the
block can tell apart.  The gripper *touches* the block if any substep had a gripper-block
contact; the steps that touch a block at rest (the onset of a push, before the force has
built up: 1-3 % of the steps in MuJoCo, whose soft contacts let the block move within the
first 10-20 ms of contact) are labelled ``free`` and counted as ``stuck_steps`` in
``dataset.json``; ``contacts.csv`` has the contact of every step.  The labels go beside the
bags in ``labels.csv`` (``stamp_ns,phase``: the stamp of the step's command, the phase name)
and into each bag as ``true_phase`` (the index into ``PHASES``, published at ``t_{k+1}``).
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .script import plan_push, waypoint_velocity
from .sim import CONTROL_DT, FetchSim

__all__ = ['PHASES', 'TOPICS', 'EpisodeRecord', 'run_episode', 'write_episode_bag',
           'record_dataset', 'MOVING_MM']

PHASES = ('free', 'push')
MOVING_MM = 0.5                 # mm per 40 ms step (12.5 mm/s): the block moves
MARKER_EVERY = 4                # substeps between marker samples: 125 Hz
STEP_NS = int(round(CONTROL_DT * 1e9))
SUBSTEP_NS = STEP_NS // 20
FIRST_STAMP_NS = 1_000_000_000
EPISODE_SLOT_NS = 100_000_000_000      # 100 s of sim time per episode: stamps never overlap
MAX_STEPS = 160
TOPICS = {
    'clock': 'rosgraph_msgs/msg/Clock',
    'joint_states': 'sensor_msgs/msg/JointState',
    'gripper_pose': 'geometry_msgs/msg/PoseStamped',
    'gripper_twist': 'geometry_msgs/msg/TwistStamped',
    'finger_wrench': 'geometry_msgs/msg/WrenchStamped',
    'mocap/block_pose': 'geometry_msgs/msg/PoseStamped',
    'cmd_vel': 'geometry_msgs/msg/TwistStamped',
    'true_phase': 'std_msgs/msg/Int32',
}


@dataclass
class EpisodeRecord:
    """Everything one episode produced, per control step k (states at t_k)."""
    direction: float
    joints: list = field(default_factory=list)       # [(names, pos, vel)]
    gripper: list = field(default_factory=list)      # [(xyz, quat xyzw)]
    gripper_velocity: list = field(default_factory=list)    # [(3,) m/s]
    wrench: list = field(default_factory=list)       # [(3,) N]
    commands: list = field(default_factory=list)     # [(3,) m/s]
    marker: list = field(default_factory=list)       # [(offset_ns, xyz, quat)] at 125 Hz
    phases: list = field(default_factory=list)       # [int] per transition
    contacts: list = field(default_factory=list)     # [bool] per transition


def _phase(substeps, start_block: np.ndarray) -> int:
    moved = np.linalg.norm(substeps[-1].block_pos[:2] - start_block[:2]) * 1e3 > MOVING_MM
    return PHASES.index('push') if moved else PHASES.index('free')


def run_episode(sim: FetchSim, seed: int, episode: int) -> EpisodeRecord:
    """Run one scripted push (the block placed by the environment's reset of ``seed``)."""
    rng = np.random.default_rng([seed, episode])
    sim.reset(int(rng.integers(2 ** 31)))
    plan = plan_push(rng, sim.block_pos(), sim.gripper_pos())
    rec = EpisodeRecord(plan.direction)
    marker_phase = int(rng.integers(MARKER_EVERY))       # the mocap clock's offset, substeps
    # the marker's clock runs before the episode: its last sample before t_0 (the block is
    # at rest after the reset, so that sample is its pose now)
    rec.marker.append((-marker_phase * SUBSTEP_NS, sim.block_pos(), sim.block_quat()))
    wrench = np.zeros(3)
    leg, held = 0, 0
    for k in range(MAX_STEPS):
        target, speed, hold = plan.waypoints[leg]
        rec.joints.append(sim.joints())
        rec.gripper.append((sim.gripper_pos(), sim.gripper_quat()))
        rec.gripper_velocity.append(sim.gripper_velocity())
        rec.wrench.append(wrench)
        v = waypoint_velocity(target, sim.gripper_pos(), speed)
        rec.commands.append(v)
        start_block = sim.block_pos()
        subs = sim.step(v)
        for i, s in enumerate(subs):
            if (i + 1 + marker_phase) % MARKER_EVERY == 0:
                rec.marker.append((k * STEP_NS + (i + 1) * SUBSTEP_NS, s.block_pos, s.block_quat))
        wrench = np.mean([s.force for s in subs], axis=0)
        rec.phases.append(_phase(subs, start_block))
        rec.contacts.append(any(s.contact for s in subs))
        if np.linalg.norm(target - sim.gripper_pos()) < 0.004 or np.linalg.norm(v) < 1e-3:
            held += 1
            if held > hold:
                leg, held = leg + 1, 0
                if leg == len(plan.waypoints):
                    break
    # the last state: its trigger (a zero command) completes the last transition; the marker
    # keeps running through one more step, so the last state has a marker sample near it
    rec.joints.append(sim.joints())
    rec.gripper.append((sim.gripper_pos(), sim.gripper_quat()))
    rec.gripper_velocity.append(sim.gripper_velocity())
    rec.wrench.append(wrench)
    rec.commands.append(np.zeros(3))
    k = len(rec.phases)
    for i, s in enumerate(sim.step(np.zeros(3))):
        if (i + 1 + marker_phase) % MARKER_EVERY == 0:
            rec.marker.append((k * STEP_NS + (i + 1) * SUBSTEP_NS, s.block_pos, s.block_quat))
    return rec
