"""The two tasks of the paper (Section IV) on the shared scene, with ground-truth phases.

A task owns the scene (one pybullet client reused across episodes), resets it for an
episode from a seed (domain randomization), applies one action per model step (0.1 s sim
time), and returns per step the observation the simulator publishes plus the true phase of
the transition just simulated, decided from the physics (contacts and object motion).
"""
from __future__ import annotations

import math

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from .mill import MillTask
from .scene import SUBSTEPS, ImpedanceGains, Scene
from .task import (ACTION_NAMES, DOWN_ORN, IDLE_LEFT_POS, PHASE_NAMES, REST_LEFT,  # noqa: F401
                   REST_RIGHT, TASKS, Observation, StepResult, Task)

# palm normal along +x (push direction), palm x axis up, fingers along -y
PUSH_ORN = Rotation.from_matrix(np.column_stack([[0, 0, 1], [0, -1, 0], [1, 0, 0]])).as_quat()


# ====================================================================================== push
class PushTask(Task):
    """Right hand pushes a filled box along +x; phases free -> stiction -> sliding."""
    name = 'push'
    DEFAULTS = dict(
        step_dx=0.01,                       # m, set-point advance per step in the pre-roll
        box_half=(0.10, 0.10, 0.09),        # m
        push_height=0.10,                   # m above the table (palm centre)
        box_mass=(3.0, 4.0),                # kg, uniform
        box_friction=(0.45, 0.6),           # box-table static Coulomb coefficient (table = 1.0)
        # kinetic / static friction of the box on the table (randomized; 1 = pybullet's single
        # coefficient). Once the box slides faster than slip_speed its friction drops to the
        # kinetic value, back to static when it is slower than stick_speed: the breakaway.
        kinetic_ratio=(0.75, 0.9),
        slip_speed=0.005, stick_speed=0.001,   # m/s
        hand_start_x=(0.38, 0.42),          # m, desired hand x at the first state
        pre_roll=4,                         # steps of motion before the first state
        gap=(0.03, 0.08),                   # m, desired palm face to box face at the start
        box_y_jitter=0.01,                  # m
        kp=300.0, dp=45.0,                  # N/m, N s/m (translational arm impedance)
        moving_threshold=0.005,             # m per step: box sliding vs still (half an advance)
        # sensor noise (standard deviations): hand position (m), box marker position (m) and
        # yaw (rad) as from a Kinect tracker, finger torques (N m)
        noise=dict(hand=0.0003, marker=0.0015, marker_yaw=0.003, finger_torque=0.003),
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
        self._init_noise(rng)
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        mass, mu = u(prm['box_mass']), u(prm['box_friction'])
        x0, gap = u(prm['hand_start_x']), u(prm['gap'])
        ratio = u(prm['kinetic_ratio']) if np.ndim(prm['kinetic_ratio']) else float(prm['kinetic_ratio'])
        self.friction = (mu, ratio * mu)          # static, kinetic
        self.sliding = False
        dy = float(rng.uniform(-prm['box_y_jitter'], prm['box_y_jitter']))
        y0, z0 = -0.42, prm['push_height']
        p.changeDynamics(self.box, -1, mass=mass, lateralFriction=mu, spinningFriction=0.0,
                         rollingFriction=0.0, physicsClientId=sc.cid)
        hx = prm['box_half'][0]
        box_pos = [x0 + gap + hx, y0 + dy, prm['box_half'][2]]
        p.resetBasePositionAndOrientation(self.box, box_pos, [0, 0, 0, 1], physicsClientId=sc.cid)
        p.resetBaseVelocity(self.box, [0, 0, 0], [0, 0, 0], physicsClientId=sc.cid)
        # the hand is already under way when the episode starts: a pre-roll of a few steps
        # with the set-point advancing as in the episode, so that s_0 is in steady free motion
        # (the lag of the impedance controller built up), not at rest
        n_pre = prm['pre_roll']
        self._place_arm('right', (x0 - n_pre * prm['step_dx'], y0, z0), PUSH_ORN, REST_RIGHT,
                        np.zeros(15))
        self._place_arm('left', IDLE_LEFT_POS, DOWN_ORN, REST_LEFT, np.full(15, 0.3))
        right, left = sc.arms['right'], sc.arms['left']
        for _ in range(n_pre):
            right.plan(right.x1 + np.array([prm['step_dx'], 0.0, 0.0]), right.o1, right.f1)
            left.keep()
            self.settle()
        return dict(box_mass=mass, box_friction=mu, kinetic_friction=ratio * mu,
                    hand_start_x=x0, gap=gap, box_dy=dy, box_start=box_pos)

    def _update_friction(self):
        """Static friction while the box rests, kinetic once it slides (with hysteresis)."""
        cid = self.scene.cid
        v = p.getBaseVelocity(self.box, physicsClientId=cid)[0]
        speed = math.hypot(v[0], v[1])
        sliding = speed > self.params['slip_speed'] or (self.sliding and
                                                        speed > self.params['stick_speed'])
        if sliding != self.sliding:
            self.sliding = sliding
            p.changeDynamics(self.box, -1, lateralFriction=self.friction[int(sliding)],
                             physicsClientId=cid)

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
        sc.arms['left'].keep()
        box0 = np.array(self.marker_pose()[0])
        hand0 = right.x.copy()
        samples = [0, 0]          # contact samples, samples
        links = right.links

        def on_substep(k):
            self._update_friction()
            if k % 2 == 1:
                samples[1] += 1
                samples[0] += bool(sc.contacts(right.body, self.box, links))

        sc.step_physics(SUBSTEPS, on_substep)
        box1 = np.array(self.marker_pose()[0])
        moved = float(np.linalg.norm((box1 - box0)[:2]))
        contact_fraction = samples[0] / samples[1]
        # the label is what the step mostly was: sliding if the box moved by more than half
        # the set-point advance, stiction if the hand touched the box for most of the step
        if samples[0] and moved > self.params['moving_threshold']:
            phase = 2
        elif contact_fraction >= 0.5:
            phase = 1
        else:
            phase = 0
        return StepResult(phase, dict(box_moved=moved, hand_moved=float(np.linalg.norm(right.x - hand0)),
                                      contact_fraction=contact_fraction))


def make_task(name: str, scene: Scene | None = None, **overrides) -> Task:
    if name == 'push':
        return PushTask(scene, **overrides)
    if name == 'mill':
        return MillTask(scene, **overrides)
    raise ValueError(f'unknown task {name!r}; expected one of {TASKS}')
