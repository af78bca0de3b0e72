"""What every simulated task is: the :class:`Task` interface on the shared scene, the observation
the simulator publishes per step, the step result with the true phase, and the names and arm
poses the tasks share (``tasks.PushTask``, ``mill.MillTask`` implement it; ``tasks.make_task``
builds one by name).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from . import hand as H
from .scene import N_ARM, N_DOF, SUBSTEPS, Scene, quat_from_axis_angle, quat_mul

TASKS = ('push', 'mill')
ACTION_NAMES = {'push': ('push_dx', 'push_dy'), 'mill': ('synergy_delta', 'wrist_rotation')}
PHASE_NAMES = {'push': ('free', 'stiction', 'sliding'), 'mill': ('open', 'contact', 'firm_grasp')}

# palm facing down (normal -z), fingers along -y ... (rotation by pi about x)
DOWN_ORN = Rotation.from_matrix(np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1]])).as_quat()
# left hand holding the mill body from the +y side: palm normal -y, palm x axis up
HOLD_ORN = Rotation.from_matrix(np.column_stack([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])).as_quat()

REST_RIGHT = np.array([0.0, 0.6, 0.0, -1.6, 0.0, -0.8, 0.0])
REST_LEFT = np.array([0.0, 0.6, 0.0, -1.6, 0.0, -0.8, 0.0])
IDLE_LEFT_POS = (0.30, 0.42, 0.55)


@dataclass
class Observation:
    """Everything published for one state s_k (all values SI, poses in frame ``world``)."""
    joint_position: np.ndarray      # (44,) in H.all_joint_names() order
    joint_velocity: np.ndarray
    joint_effort: np.ndarray        # applied joint torques
    finger_desired: np.ndarray      # (30,) finger impedance set-points, H.finger names left+right
    finger_torque: np.ndarray       # (30,) measured finger torques
    hand_pose: tuple                # ((x, y, z), (qx, qy, qz, qw)) of the active (right) hand
    desired_hand_pose: tuple
    marker_pose: tuple
    # noise-free ground truth of the measured poses (not published; for tests and diagnostics)
    hand_pose_true: tuple = None
    marker_pose_true: tuple = None


@dataclass
class StepResult:
    phase: int
    info: dict = field(default_factory=dict)


class Task:
    name = ''

    def __init__(self, scene: Scene | None = None, **overrides):
        self.scene = scene or Scene()
        self.params = dict(self.DEFAULTS)
        self.params.update(overrides)
        self.action_names = ACTION_NAMES[self.name]
        self.phase_names = PHASE_NAMES[self.name]
        self._build()
        self._saved = p.saveState(physicsClientId=self.scene.cid)

    # -- helpers
    def _restore(self):
        """Back to the saved initial state, with no contact cache left from the last episode
        (bullet warm-starts contacts from persistent manifolds; those must not carry over, or an
        episode would depend on the one before)."""
        cid = self.scene.cid
        for k, body in enumerate(self._free_bodies()):
            p.resetBasePositionAndOrientation(body, [50.0 + 5 * k, 50.0, 50.0], [0, 0, 0, 1],
                                              physicsClientId=cid)
        # one joint at a time (a batched reset leaves the broadphase in another state, and the
        # order of getContactPoints in the next episode would depend on the episode before)
        for arm in self.scene.arms.values():
            for j in arm.dofs:
                p.resetJointState(arm.body, j, 0.0, 0.0, physicsClientId=cid)
        p.performCollisionDetection(physicsClientId=cid)
        p.restoreState(self._saved, physicsClientId=cid)

    def _free_bodies(self):
        return []

    def _place_arm(self, side, pos, orn, rest, fingers):
        sc = self.scene
        q = sc.ik(side, pos, orn, rest, fingers=fingers)
        arm = sc.arms[side]
        arm.q_rest = q.copy()
        arm.hold(arm.x, orn, fingers)   # hold where IK really put it
        return q

    def observe(self) -> Observation:
        sc = self.scene
        arms = [sc.arms[side] for side in H.SIDES]     # joint_states order: left, right
        eff = np.array([t for arm in arms for t in (arm.tau or [0.0] * N_DOF)])
        ftau = np.concatenate([eff[N_ARM:N_DOF], eff[N_DOF + N_ARM:]])
        right = sc.arms['right']
        hand = (tuple(right.x), tuple(right.orn))
        marker = self.marker_pose()
        hand_m, marker_m = hand, marker
        nz = self.params['noise']
        rng = getattr(self, '_noise_rng', None)
        if rng is not None:
            # sensor noise (seeded per episode): hand pose from the arm's kinematics, the marker
            # from the camera tracker, finger torques from the joint torque sensors
            hand_m = (tuple(np.asarray(hand[0]) + rng.normal(0.0, nz['hand'], 3)), hand[1])
            dyaw = rng.normal(0.0, nz['marker_yaw'])
            orn = quat_mul(quat_from_axis_angle((0, 0, 1), dyaw), marker[1])
            marker_m = (tuple(np.asarray(marker[0]) + rng.normal(0.0, nz['marker'], 3)),
                        tuple(orn))
            tau_noise = rng.normal(0.0, nz['finger_torque'], 30)
            ftau = ftau + tau_noise
            eff[7:22] += tau_noise[:15]
            eff[29:44] += tau_noise[15:]
        return Observation(np.concatenate([arm.q for arm in arms]),
                           np.concatenate([arm.qd for arm in arms]), eff,
                           np.concatenate([arm.f1 for arm in arms]), ftau, hand_m,
                           (tuple(right.x1), tuple(right.o1)), marker_m,
                           hand_pose_true=hand, marker_pose_true=marker)

    def _init_noise(self, rng: np.random.Generator):
        """A separate stream for the sensor noise, drawn first from the episode's rng."""
        seed = int(rng.integers(0, 2**63 - 1))
        nz = self.params['noise']
        self._noise_rng = np.random.default_rng(seed) if any(nz.values()) else None

    def settle(self, n=SUBSTEPS):
        self.scene.step_physics(n)
