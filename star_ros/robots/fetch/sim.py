"""The Fetch arm of gymnasium-robotics on MuJoCo, stepped substep by substep.

The environment's own ``step`` hides the 20 physics substeps of one 25 Hz control step; a
recorder needs them: the block marker is sampled at 125 Hz (every 4th substep, with its own
phase, like a mocap system not synchronised with the robot) and the contacts of every
substep decide the ground-truth phase.  The control is the environment's: a Cartesian
position increment of the gripper (``action * 0.05`` m, applied to the mocap body welded to
the gripper), i.e. a position-controlled arm commanded by velocity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['FetchSim', 'Substep', 'ENV_ID', 'CONTROL_DT', 'MAX_SPEED']

ENV_ID = 'FetchPush-v4'
N_SUBSTEPS = 20
TIMESTEP = 0.002
CONTROL_DT = N_SUBSTEPS * TIMESTEP          # 0.04 s: 25 Hz
MAX_STEP = 0.05                             # m per control step at |action| = 1 (the env's scale)
MAX_SPEED = MAX_STEP / CONTROL_DT           # 1.25 m/s
FINGER_BODIES = ('robot0:r_gripper_finger_link', 'robot0:l_gripper_finger_link')
GRIPPER_BODIES = FINGER_BODIES + ('robot0:gripper_link',)
NEAR = 0.15                                 # m: beyond this block-gripper distance no contact


@dataclass
class Substep:
    """What one physics substep left: the block's pose and the gripper-block contact."""
    time: float                 # s since the episode start
    block_pos: np.ndarray       # (3,) m, world
    block_quat: np.ndarray      # (4,) x, y, z, w
    contact: bool               # any gripper-block contact
    force: np.ndarray           # (3,) N, world: contact force of the block on the gripper


def _quat_xyzw(wxyz) -> np.ndarray:
    w, x, y, z = wxyz
    return np.array([x, y, z, w], dtype=float)


class FetchSim:
    """One FetchPush environment; :meth:`reset` starts an episode, :meth:`step` runs one
    control step and returns its substeps."""

    def __init__(self):
        import gymnasium as gym
        import gymnasium_robotics
        import mujoco
        gym.register_envs(gymnasium_robotics)
        self.mj = mujoco
        self.env = gym.make(ENV_ID).unwrapped
        m = self.env.model
        if abs(m.opt.timestep - TIMESTEP) > 1e-12 or self.env.n_substeps != N_SUBSTEPS:
            raise RuntimeError(f'{ENV_ID}: expected {N_SUBSTEPS} substeps of {TIMESTEP} s, got '
                               f'{self.env.n_substeps} of {m.opt.timestep}')
        body = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        self.block_body = body('object0')
        self.block_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, 'object0')
        self.gripper_bodies = {body(b) for b in GRIPPER_BODIES}
        self.grip_body = body('robot0:gripper_link')
        self.joint_names = [n for n in self.env._model_names.joint_names
                            if n.startswith('robot0:') and 'slide' not in n]
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in self.joint_names]
        self._qpos = np.array([m.jnt_qposadr[j] for j in jid])
        self._qvel = np.array([m.jnt_dofadr[j] for j in jid])
        self.t = 0.0

    # ------------------------------------------------------------------ state
    def reset(self, seed: int, block_xy=None) -> None:
        self.env.reset(seed=int(seed))
        if block_xy is not None:
            q = self.env._utils.get_joint_qpos(self.env.model, self.env.data, 'object0:joint')
            q = q.copy()
            q[:2] = block_xy
            self.env._utils.set_joint_qpos(self.env.model, self.env.data, 'object0:joint', q)
            self.mj.mj_forward(self.env.model, self.env.data)
        self.t = 0.0

    def gripper_pos(self) -> np.ndarray:
        return self.env._utils.get_site_xpos(self.env.model, self.env.data, 'robot0:grip').copy()

    def gripper_velocity(self) -> np.ndarray:
        """(3,) m/s: the grip site's linear velocity in the world frame."""
        return np.asarray(self.env._utils.get_site_xvelp(self.env.model, self.env.data,
                                                         'robot0:grip'), dtype=float).copy()

    def gripper_quat(self) -> np.ndarray:
        mat = self.env._utils.get_site_xmat(self.env.model, self.env.data, 'robot0:grip')
        q = np.zeros(4)
        self.mj.mju_mat2Quat(q, np.asarray(mat, dtype=float).ravel())
        return _quat_xyzw(q)

    def block_pos(self) -> np.ndarray:
        return self.env.data.xpos[self.block_body].copy()

    def block_quat(self) -> np.ndarray:
        return _quat_xyzw(self.env.data.xquat[self.block_body])

    def joints(self):
        """(names, positions (rad or m), velocities) of the arm's own joints."""
        d = self.env.data
        return list(self.joint_names), d.qpos[self._qpos].copy(), d.qvel[self._qvel].copy()

    # ------------------------------------------------------------------ contact
    def gripper_block_contact(self):
        """(contact?, force (3,) N in world): the contact forces between the gripper bodies
        (fingers and gripper link) and the block, summed -- the force the block exerts on
        the gripper, what a force sensor between the wrist and the fingers would read
        (minus the fingers' own weight and inertia, which this sum leaves out)."""
        m, d, mj = self.env.model, self.env.data, self.mj
        total = np.zeros(3)
        if d.ncon == 0 or np.linalg.norm(d.xpos[self.block_body] - d.xpos[self.grip_body]) > NEAR:
            return False, total             # too far apart to touch: skip the contact list
        g1, g2 = d.contact.geom1, d.contact.geom2
        other = np.where(g1 == self.block_geom, g2, np.where(g2 == self.block_geom, g1, -1))
        hits = [i for i in np.flatnonzero(other >= 0)
                if int(m.geom_bodyid[other[i]]) in self.gripper_bodies]
        f6 = np.zeros(6)
        for i in hits:
            mj.mj_contactForce(m, d, int(i), f6)
            frame = d.contact.frame[i].reshape(3, 3)       # rows: normal, tangent1, tangent2
            world = frame.T @ f6[:3]                       # force of geom1 on geom2
            total += world if g2[i] != self.block_geom else -world
        touching = bool(hits)
        return touching, total

    # ------------------------------------------------------------------ step
    def step(self, velocity) -> list[Substep]:
        """Command the gripper velocity ``velocity`` (3,) m/s for one control step (the
        env's action, clipped to its range) and run the 20 physics substeps."""
        action = np.clip(np.asarray(velocity, dtype=float) / MAX_SPEED, -1.0, 1.0)
        self.env._set_action(np.concatenate([action, [0.0]]))
        out = []
        m, d = self.env.model, self.env.data
        for _ in range(N_SUBSTEPS):
            self.mj.mj_step(m, d)
            self.t += TIMESTEP
            touching, force = self.gripper_block_contact()
            out.append(Substep(self.t, self.block_pos(), self.block_quat(), touching, force))
        self.env._step_callback()
        return out
