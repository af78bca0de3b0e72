"""The two tasks of the paper (Section IV) on the shared scene, with ground-truth phases.

A task owns the scene (one pybullet client reused across episodes), resets it for an
episode from a seed (domain randomization), applies one action per model step (0.1 s sim
time), and returns per step the observation the simulator publishes plus the true phase of
the transition just simulated, decided from the physics (contacts and object motion).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from . import hand as H
from .scene import SUBSTEPS, ImpedanceGains, Scene

TASKS = ('push', 'mill')
ACTION_NAMES = {'push': ('push_dx', 'push_dy'), 'mill': ('synergy_delta', 'wrist_rotation')}
PHASE_NAMES = {'push': ('free', 'stiction', 'sliding'), 'mill': ('open', 'contact', 'firm_grasp')}

# palm normal along +x (push direction), palm x axis up, fingers along -y
PUSH_ORN = Rotation.from_matrix(np.column_stack([[0, 0, 1], [0, -1, 0], [1, 0, 0]])).as_quat()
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


@dataclass
class StepResult:
    phase: int
    info: dict = field(default_factory=dict)


def finger_names_both() -> list[str]:
    return H.finger_joint_names('left') + H.finger_joint_names('right')


class Task:
    name = ''
    n_steps_default = 30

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
        pos, vel, eff, fdes, ftau = [], [], [], [], []
        for side in H.SIDES:
            arm = sc.arms[side]
            order = arm.arm_idx + arm.finger_idx
            pos.append(arm.q[order])
            vel.append(arm.qd[order])
            eff.append(arm.tau[order] if arm.tau is not None else np.zeros(22))
            fdes.append(arm.f1)
            ftau.append(arm.tau[arm.finger_idx] if arm.tau is not None else np.zeros(15))
        right = sc.arms['right']
        return Observation(np.concatenate(pos), np.concatenate(vel), np.concatenate(eff),
                           np.concatenate(fdes), np.concatenate(ftau),
                           (tuple(right.x), tuple(right.orn)),
                           (tuple(right.x1), tuple(right.o1)),
                           self.marker_pose())

    def settle(self, n=SUBSTEPS):
        self.scene.step_physics(n)


# ====================================================================================== push
class PushTask(Task):
    """Right hand pushes a filled box along +x; phases free -> stiction -> sliding."""
    name = 'push'
    DEFAULTS = dict(
        n_steps=30, step_dx=0.01,
        box_half=(0.10, 0.10, 0.09),        # m
        push_height=0.10,                   # m above the table (palm centre)
        box_mass=(3.0, 4.0),                # kg, uniform
        box_friction=(0.45, 0.6),           # box-table Coulomb coefficient (table = 1.0)
        hand_start_x=(0.38, 0.42),          # m
        gap=(0.03, 0.08),                   # m, palm face to box face at the start
        box_y_jitter=0.01,                  # m
        kp=300.0, dp=45.0,                  # N/m, N s/m (translational arm impedance)
        moving_threshold=0.003,             # m per step: box moving (sliding) vs still
    )

    def _build(self):
        sc, prm = self.scene, self.params
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(prm['box_half']),
                                     physicsClientId=sc.cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(prm['box_half']),
                                  rgbaColor=[0.8, 0.5, 0.2, 1], physicsClientId=sc.cid)
        self.box = p.createMultiBody(3.0, col, vis, basePosition=[1.0, -0.42, prm['box_half'][2]],
                                     physicsClientId=sc.cid)
        for arm in sc.arms.values():
            arm.gains = ImpedanceGains(kp=prm['kp'], dp=prm['dp'])
        sc.arms['left'].idle_every = 4       # the left arm only waits in the pushing task

    def reset(self, rng: np.random.Generator) -> dict:
        sc, prm = self.scene, self.params
        self._restore()
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        mass, mu = u(prm['box_mass']), u(prm['box_friction'])
        x0, gap = u(prm['hand_start_x']), u(prm['gap'])
        dy = float(rng.uniform(-prm['box_y_jitter'], prm['box_y_jitter']))
        y0, z0 = -0.42, prm['push_height']
        p.changeDynamics(self.box, -1, mass=mass, lateralFriction=mu, spinningFriction=0.0,
                         rollingFriction=0.0, physicsClientId=sc.cid)
        hx = prm['box_half'][0]
        box_pos = [x0 + gap + hx, y0 + dy, prm['box_half'][2]]
        p.resetBasePositionAndOrientation(self.box, box_pos, [0, 0, 0, 1], physicsClientId=sc.cid)
        p.resetBaseVelocity(self.box, [0, 0, 0], [0, 0, 0], physicsClientId=sc.cid)
        self._place_arm('right', (x0, y0, z0), PUSH_ORN, REST_RIGHT, np.zeros(15))
        self._place_arm('left', IDLE_LEFT_POS, DOWN_ORN, REST_LEFT, np.full(15, 0.3))
        self.settle()
        self.k = 0
        self.contact_seen = False
        return dict(box_mass=mass, box_friction=mu, hand_start_x=x0, gap=gap, box_dy=dy,
                    box_start=box_pos)

    def _free_bodies(self):
        return [self.box]

    def marker_pose(self):
        pos, orn = p.getBasePositionAndOrientation(self.box, physicsClientId=self.scene.cid)
        return (tuple(pos), tuple(orn))

    def apply(self, action) -> StepResult:
        sc = self.scene
        right = sc.arms['right']
        dx, dy = float(action[0]), float(action[1])
        right.plan(right.x1 + np.array([dx, dy, 0.0]), right.o1, right.f1)
        left = sc.arms['left']
        left.plan(left.x1, left.o1, left.f1)
        box0 = np.array(self.marker_pose()[0])
        hand0 = right.x.copy()
        contact = [False]
        links = right.links

        def on_substep(k):
            if not contact[0] and sc.contacts(right.body, self.box, links):
                contact[0] = True

        sc.step_physics(SUBSTEPS, on_substep)
        box1 = np.array(self.marker_pose()[0])
        moved = float(np.linalg.norm((box1 - box0)[:2]))
        if contact[0] and moved > self.params['moving_threshold']:
            phase = 2
        elif contact[0]:
            phase = 1
        else:
            phase = 0
        self.k += 1
        return StepResult(phase, dict(box_moved=moved, hand_moved=float(np.linalg.norm(right.x - hand0)),
                                      contact=contact[0]))


def make_task(name: str, scene: Scene | None = None, **overrides) -> Task:
    if name == 'push':
        return PushTask(scene, **overrides)
    if name == 'mill':
        from .mill import MillTask
        return MillTask(scene, **overrides)
    raise ValueError(f'unknown task {name!r}; expected one of {TASKS}')
