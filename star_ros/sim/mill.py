"""Pepper-mill task: the left hand holds the mill, the right hand grasps and twists its cap.

The mill is a body cylinder with a cap on a revolute joint about the mill axis (vertical).
Cap friction: a velocity motor with target 0 and maximal torque ``cap_friction`` (the usual
pybullet joint-friction model), so the cap turns only when the fingers' friction torque
exceeds it.  The left hand holds the body through a fixed constraint (the grasp).  The right
hand is palm-down above the cap; its fingers close along the eigengrasp (``hand.eigengrasp``),
and the wrist rotates about the mill axis through the arm's task-space impedance set-point.

Ground truth per transition (decided from the physics of the step):
  0 open      no contact between the right hand and the cap;
  1 contact   touching, but the grip's friction capacity sum(mu N_i r_i) < cap friction, so
              turning the wrist does not turn the cap (the fingers slide on it);
  2 firm      friction capacity >= FIRM_MARGIN x cap friction (mean over the step): the cap
              turns with the hand.  The margin is empirical: pybullet's contacts creep, and
              below about 3x the nominal capacity a twisting hand slips on the cap
              (10-30 % of the wrist rotation reaches the cap); above it the cap follows.
When the wrist turned by more than TWIST_MIN in the step (and the hand touches the cap), the
cap's own motion decides between 1 and 2: firm if it turned by at least half the wrist's
rotation, contact if by less than a fifth (the fingers slipped).
"""
from __future__ import annotations

import math

import numpy as np
import pybullet as p

from . import hand as H
from .scene import SUBSTEPS, ImpedanceGains, quat_from_axis_angle, quat_mul, yaw_of
from .task import DOWN_ORN, HOLD_ORN, REST_LEFT, REST_RIGHT, StepResult, Task


class MillTask(Task):
    name = 'mill'
    FIRM_MARGIN = 3.0
    SAMPLE_EVERY = 2      # physics steps between contact samples for the label
    TWIST_MIN = 0.03      # rad of wrist rotation in a step for the cap's motion to decide
    DEFAULTS = dict(
        axis_xy=(0.55, 0.0),
        body_radius=0.03, body_height=0.16, body_bottom=0.03, body_mass=(0.2, 0.35),
        cap_radius=0.035, cap_height=0.07, cap_mass=(0.08, 0.16),   # kg (randomized)
        cap_friction=(0.12, 0.2),          # N m (randomized)
        cap_lateral_friction=(0.8, 1.0),   # cap surface (fingers 1.0; combined = product)
        clearance=0.012,                   # palm face above the cap top (m)
        finger_stiffness=(0.9, 1.1),       # N m/rad (randomized)
        kp=800.0, dp=60.0, ko=30.0, do=0.5,
        left_kp=1500.0, left_dp=90.0,
        yaw0=(-0.3, 0.3),                  # initial desired wrist yaw (rad)
        cap_angle0=(-math.pi, math.pi),    # initial cap angle (rad)
        sigma0=(2.2, 2.8),                 # initial (pre-shaped, open) synergy (rad)
        # sensor noise (standard deviations): hand position (m), cap marker position (m) and
        # angle (rad) as from a webcam AR marker, finger joint torques (N m)
        noise=dict(hand=0.0003, marker=0.001, marker_yaw=0.004, finger_torque=0.003),
    )

    def _build(self):
        sc, prm = self.scene, self.params
        cid = sc.cid
        ax, ay = prm['axis_xy']
        rb, hb, rc, hc = prm['body_radius'], prm['body_height'], prm['cap_radius'], prm['cap_height']
        body_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=rb, height=hb, physicsClientId=cid)
        body_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=rb, length=hb,
                                       rgbaColor=[0.4, 0.25, 0.1, 1], physicsClientId=cid)
        cap_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=rc, height=hc, physicsClientId=cid)
        cap_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=rc, length=hc,
                                      rgbaColor=[0.5, 0.3, 0.12, 1], physicsClientId=cid)
        self.body_center = np.array([ax, ay, prm['body_bottom'] + hb / 2])
        self.mill = p.createMultiBody(
            float(np.mean(prm['body_mass'])), body_col, body_vis,
            basePosition=self.body_center.tolist(),
            linkMasses=[float(np.mean(prm['cap_mass']))], linkCollisionShapeIndices=[cap_col],
            linkVisualShapeIndices=[cap_vis], linkPositions=[[0, 0, hb / 2 + hc / 2]],
            linkOrientations=[[0, 0, 0, 1]], linkInertialFramePositions=[[0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
            linkJointTypes=[p.JOINT_REVOLUTE], linkJointAxis=[[0, 0, 1]], physicsClientId=cid)
        self.cap_top = prm['body_bottom'] + hb + hc
        for arm in sc.arms.values():
            arm.gains = ImpedanceGains(kp=prm['kp'], dp=prm['dp'], ko=prm['ko'], do=prm['do'])
        sc.arms['left'].gains = ImpedanceGains(kp=prm['left_kp'], dp=prm['left_dp'])
        self.grip = None
        self.eig = H.eigengrasp_vector('right')
        self.hand_pos = np.array([ax, ay, self.cap_top + prm['clearance']])

    def reset(self, rng: np.random.Generator) -> dict:
        sc, prm = self.scene, self.params
        cid = sc.cid
        if self.grip is not None:
            p.removeConstraint(self.grip, physicsClientId=cid)
            self.grip = None
        self._restore()
        self._init_noise(rng)
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        self.cap_friction = u(prm['cap_friction'])
        self.cap_mu = u(prm['cap_lateral_friction'])
        kf = u(prm['finger_stiffness'])
        yaw0 = u(prm['yaw0'])
        cap0 = u(prm['cap_angle0'])
        sigma0 = u(prm['sigma0'])
        body_mass, cap_mass = u(prm['body_mass']), u(prm['cap_mass'])
        p.changeDynamics(self.mill, -1, mass=body_mass, physicsClientId=cid)
        p.changeDynamics(self.mill, 0, mass=cap_mass, physicsClientId=cid)
        p.changeDynamics(self.mill, 0, lateralFriction=self.cap_mu, physicsClientId=cid)
        p.resetBasePositionAndOrientation(self.mill, self.body_center.tolist(), [0, 0, 0, 1],
                                          physicsClientId=cid)
        p.resetJointState(self.mill, 0, cap0, 0.0, physicsClientId=cid)
        p.setJointMotorControl2(self.mill, 0, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=self.cap_friction, physicsClientId=cid)
        # left hand on the body, from the +y side, and the grasp as a fixed constraint
        left_pos = self.body_center + np.array([0.0, prm['body_radius'] + 0.002, 0.0])
        self._place_arm('left', left_pos, HOLD_ORN, REST_LEFT, np.full(15, 0.2))
        left = sc.arms['left']
        lpos, lorn = left.x, left.orn
        inv_p, inv_o = p.invertTransform(lpos.tolist(), lorn.tolist())
        rel_p, rel_o = p.multiplyTransforms(inv_p, inv_o, self.body_center.tolist(), [0, 0, 0, 1])
        self.grip = p.createConstraint(left.body, left.tcp, self.mill, -1, p.JOINT_FIXED, [0, 0, 0],
                                       rel_p, [0, 0, 0], parentFrameOrientation=rel_o,
                                       physicsClientId=cid)
        p.changeConstraint(self.grip, maxForce=2000, physicsClientId=cid)
        # right hand palm-down over the cap, fingers open
        orn = quat_mul(quat_from_axis_angle((0, 0, 1), yaw0), DOWN_ORN)
        self._place_arm('right', self.hand_pos, orn, REST_RIGHT, sigma0 * self.eig)
        sc.arms['right'].gains.k_finger = kf
        self.sigma_d = sigma0
        self.yaw_d = yaw0
        self.settle()
        return dict(cap_friction=self.cap_friction, cap_lateral_friction=self.cap_mu,
                    finger_stiffness=kf, yaw0=yaw0, cap_angle0=cap0, sigma0=sigma0,
                    body_mass=body_mass, cap_mass=cap_mass)

    def _free_bodies(self):
        return [self.mill]

    def marker_pose(self):
        ls = p.getLinkState(self.mill, 0, computeForwardKinematics=1, physicsClientId=self.scene.cid)
        return (tuple(ls[4]), tuple(ls[5]))

    def cap_angle(self):
        return p.getJointState(self.mill, 0, physicsClientId=self.scene.cid)[0]

    def grip_capacity(self):
        """(in contact, friction torque capacity sum mu N_i r_i about the mill axis)."""
        sc = self.scene
        right = sc.arms['right']
        mu = self.cap_mu * 1.0          # cap surface x finger surface (1.0)
        # the cap pose first: its forward kinematics refreshes the contact points' positions
        cap_xy = np.array(self.marker_pose()[0][:2])
        capacity, touching = 0.0, False
        for c in sc.contacts(right.body, self.mill, right.links):
            if c[4] != 0:               # link 0 of the mill is the cap
                continue
            d = np.array(c[6][:2]) - cap_xy
            capacity += mu * c[9] * math.sqrt(d.dot(d))      # lever arm = np.linalg.norm(d)
            touching = True
        return touching, capacity

    def apply(self, action) -> StepResult:
        sc = self.scene
        right, left = sc.arms['right'], sc.arms['left']
        dsig, dyaw = float(action[0]), float(action[1])
        self.sigma_d = float(np.clip(self.sigma_d + dsig, -0.5, 6.0))
        self.yaw_d += dyaw
        q_d = np.clip(self.sigma_d * self.eig, H.FINGER_LIMITS[0], H.FINGER_LIMITS[1])
        orn = quat_mul(quat_from_axis_angle((0, 0, 1), self.yaw_d), DOWN_ORN)
        right.plan(right.x1, orn, q_d)
        left.keep()
        cap0 = self.cap_angle()
        hand_yaw0 = yaw_of(right.orn)
        stats = dict(touch=0, capacity=0.0)

        def on_substep(k):
            if k % self.SAMPLE_EVERY:
                return
            touching, capacity = self.grip_capacity()
            stats['touch'] += int(touching)
            stats['capacity'] += capacity

        sc.step_physics(SUBSTEPS, on_substep)
        mean_capacity = stats['capacity'] / len(range(0, SUBSTEPS, self.SAMPLE_EVERY))
        dcap = self.cap_angle() - cap0
        dhand = (yaw_of(right.orn) - hand_yaw0 + math.pi) % (2 * math.pi) - math.pi
        if mean_capacity >= self.FIRM_MARGIN * self.cap_friction:
            phase = 2
        elif stats['touch'] > 0:
            phase = 1
        else:
            phase = 0
        if stats['touch'] > 0 and abs(dhand) >= self.TWIST_MIN:
            # the wrist turned: what the cap did decides (object motion relative to the hand)
            ratio = dcap / dhand
            if ratio >= 0.5:
                phase = 2
            elif ratio < 0.2 and phase == 2:
                phase = 1
        return StepResult(phase, dict(capacity=mean_capacity, touch=stats['touch'],
                                      cap_turned=dcap, hand_turned=dhand,
                                      cap_friction=self.cap_friction))
