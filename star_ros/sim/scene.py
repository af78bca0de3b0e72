"""The pybullet scene: a table, two KUKA iiwa arms with five-finger hands, and the task object.

Arms are torque controlled (default motors disabled) by a task-space impedance controller:
``tau = J^T [K_p (x_d - x) - D_p v ; K_o e_o(R_d R^T) - D_o w] + N^T tau_posture + c(q, qd) + g(q)``
with the Coriolis/gravity term from ``calculateInverseDynamics``.  Fingers are in joint-space
impedance ``tau = K_f (q_d - q) - D_f qd + g_f(q)``: a blocked finger's torque rises with the
set-point.  One physics client per scene, ``p.DIRECT`` only; episodes restart from a saved
state (``restoreState``) so that an episode depends only on its own seed.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
import pybullet_data

from . import hand as H

PHYSICS_HZ = 240
MODEL_DT = 0.1
SUBSTEPS = int(round(PHYSICS_HZ * MODEL_DT))
JAC_EVERY = 2         # physics steps between Jacobian updates of the arm controllers
GRAVITY = 9.81

PEDESTAL = 0.15        # the arms stand on 15 cm blocks on the table
BASES = {'left': (0.0, 0.42, PEDESTAL), 'right': (0.0, -0.42, PEDESTAL)}
ARM_LIMITS = np.array([2.96, 2.09, 2.96, 2.09, 2.96, 2.09, 3.05]) - 0.05


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def quat_conj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_from_axis_angle(axis, angle):
    axis = np.asarray(axis, float)
    s = math.sin(angle / 2)
    return np.array([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2)])


def rotvec_error(q_des, q_cur):
    """Rotation vector of q_des * q_cur^-1 (world frame); plain floats (hot path)."""
    ax, ay, az, aw = float(q_des[0]), float(q_des[1]), float(q_des[2]), float(q_des[3])
    bx, by, bz, bw = -float(q_cur[0]), -float(q_cur[1]), -float(q_cur[2]), float(q_cur[3])
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return np.zeros(3)
    k = 2.0 * math.atan2(s, w) / s
    return np.array([x * k, y * k, z * k])


def yaw_of(q):
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class ImpedanceGains:
    kp: float = 300.0      # N/m
    dp: float = 45.0       # N s/m
    ko: float = 30.0       # N m/rad
    do: float = 0.5        # N m s/rad
    k_null: float = 4.0    # N m/rad, posture in the null space
    d_joint: float = 0.4   # N m s/rad, joint damping of the arm
    k_finger: float = 1.0  # N m/rad
    d_finger: float = 0.02  # N m s/rad
    thumb_scale: float = 1.0   # stiffness scale of the thumb joints


@dataclass
class Arm:
    side: str
    cid: int
    body: int
    dofs: list            # joint indices of all 22 movable joints (DOF order)
    arm_idx: list         # positions of the 7 arm joints in dofs
    finger_idx: list      # positions of the 15 finger joints in dofs
    tcp: int              # link index of the tool-centre point
    links: set            # link indices of the hand (palm, phalanges, tcp)
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    q_rest: np.ndarray = None
    # set-points: start and end of the current model step (interpolated per physics step)
    x0: np.ndarray = None
    x1: np.ndarray = None
    o0: np.ndarray = None
    o1: np.ndarray = None
    f0: np.ndarray = None
    f1: np.ndarray = None
    # latest measurements / commands
    q: np.ndarray = None
    qd: np.ndarray = None
    tau: np.ndarray = None
    x: np.ndarray = None
    orn: np.ndarray = None
    x_des: np.ndarray = None
    o_des: np.ndarray = None
    f_des: np.ndarray = None
    idle_every: int = 1   # > 1: an idle arm recomputes its torques every idle_every steps

    def read(self):
        states = p.getJointStates(self.body, self.dofs, physicsClientId=self.cid)
        self.q = np.array([s[0] for s in states])
        self.qd = np.array([s[1] for s in states])
        ls = p.getLinkState(self.body, self.tcp, computeForwardKinematics=1,
                            physicsClientId=self.cid)
        self.x = np.array(ls[4])
        self.orn = np.array(ls[5])

    def control(self, alpha: float):
        """Compute and apply the torques for interpolation factor ``alpha`` in [0, 1].

        DOF order: the 7 arm joints, then the 15 finger joints (checked at load).  The
        Jacobian and the null-space projector are refreshed every ``JAC_EVERY`` physics steps
        (they change little in 1/120 s); everything else every step."""
        g = self.gains
        self._tick = getattr(self, '_tick', -1) + 1
        if self.idle_every > 1 and self._tick % self.idle_every and self.tau is not None:
            # an idle arm (holding still, nothing to touch): torques refreshed less often
            p.setJointMotorControlArray(self.body, self.dofs, p.TORQUE_CONTROL,
                                        forces=self._tau_list, physicsClientId=self.cid)
            return
        self.read()
        q, qd = self.q, self.qd
        x_d = self.x0 + alpha * (self.x1 - self.x0)
        o_d = self.o1 if self.o0 is self.o1 else _slerp(self.o0, self.o1, alpha)
        f_d = self.f0 + alpha * (self.f1 - self.f0)
        self.x_des, self.o_des, self.f_des = x_d, o_d, f_d
        ql, qdl = q.tolist(), qd.tolist()
        zeros = [0.0] * 22
        bias = np.array(p.calculateInverseDynamics(self.body, ql, qdl, zeros,
                                                   physicsClientId=self.cid))
        if self._tick % JAC_EVERY == 0 or getattr(self, '_J', None) is None:
            jl, ja = p.calculateJacobian(self.body, self.tcp, [0, 0, 0], ql, zeros, zeros,
                                         physicsClientId=self.cid)
            J = np.empty((6, 7))
            J[:3] = np.array(jl)[:, :7]
            J[3:] = np.array(ja)[:, :7]
            self._J, self._JT = J, J.T.copy()
            # dynamically inconsistent null-space projector N = I - J^T (J J^T)^-1 J
            self._N = np.eye(7) - self._JT @ np.linalg.solve(J @ self._JT + 1e-6 * np.eye(6), J)
        J, JT = self._J, self._JT
        qa, qda = q[:7], qd[:7]
        twist = J @ qda
        F = np.empty(6)
        F[:3] = g.kp * (x_d - self.x) - g.dp * twist[:3]
        F[3:] = g.ko * rotvec_error(o_d, self.orn) - g.do * twist[3:]
        tau = np.empty(22)
        tau[:7] = JT @ F + self._N @ (g.k_null * (self.q_rest - qa)) - g.d_joint * qda + bias[:7]
        kf, df = self._finger_gains(g)
        tau_f = kf * (f_d - q[7:]) - df * qd[7:]
        tau[7:] = tau_f + bias[7:]
        self.tau = tau
        self.tau_finger_impedance = tau_f
        self._tau_list = tau.tolist()
        p.setJointMotorControlArray(self.body, self.dofs, p.TORQUE_CONTROL, forces=self._tau_list,
                                    physicsClientId=self.cid)

    def _finger_gains(self, g):
        key = (g.k_finger, g.d_finger, g.thumb_scale)
        if getattr(self, '_fg_key', None) != key:
            kf = np.full(15, g.k_finger)
            df = np.full(15, g.d_finger)
            kf[:3] *= g.thumb_scale
            df[:3] *= g.thumb_scale
            self._fg_key, self._fg = key, (kf, df)
        return self._fg

    def reset_controller(self):
        self._J = None
        self._tick = -1

    def hold(self, x, orn, fingers):
        self.x0 = self.x1 = np.asarray(x, float)
        self.o0 = self.o1 = np.asarray(orn, float)
        self.f0 = self.f1 = np.asarray(fingers, float)
        self.x_des, self.o_des, self.f_des = self.x0, self.o0, self.f0

    def plan(self, x1, o1, f1):
        """Set-points for the next model step (from the current end set-points)."""
        self.x0, self.o0, self.f0 = self.x1, self.o1, self.f1
        self.x1, self.o1, self.f1 = (np.asarray(x1, float), np.asarray(o1, float),
                                     np.asarray(f1, float))


def _slerp(a, b, t):
    if t <= 0:
        return a
    if t >= 1:
        return b
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        r = a + t * (b - a)
        return r / np.linalg.norm(r)
    th = math.acos(d)
    return (math.sin((1 - t) * th) * a + math.sin(t * th) * b) / math.sin(th)


class Scene:
    """Table + two arms with hands in one ``p.DIRECT`` client."""

    def __init__(self, cache_dir: str | None = None, solver_iterations: int = 30):
        self.cid = p.connect(p.DIRECT)
        cid = self.cid
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / PHYSICS_HZ, numSubSteps=0,
                                    numSolverIterations=solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=cid)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=cid)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.7, 0.9, 0.025], physicsClientId=cid)
        self.table = p.createMultiBody(0, col, -1, basePosition=[0.45, 0, -0.025],
                                       physicsClientId=cid)
        p.changeDynamics(self.table, -1, lateralFriction=1.0, physicsClientId=cid)
        pcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.12, 0.12, PEDESTAL / 2],
                                      physicsClientId=cid)
        self.pedestals = [p.createMultiBody(0, pcol, -1, basePosition=[b[0], b[1], PEDESTAL / 2],
                                            physicsClientId=cid) for b in BASES.values()]
        # one shared cache directory; file names carry a hash of the content
        cache_dir = cache_dir or os.path.join(tempfile.gettempdir(),
                                              f'star_ros_sim_urdf_{os.getuid()}')
        urdfs = H.write_arm_urdfs(cache_dir, pybullet_data.getDataPath())
        self.arms = {}
        for side in H.SIDES:
            body = p.loadURDF(urdfs[side], BASES[side], [0, 0, 0, 1], useFixedBase=True,
                              flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
            names = {}
            for j in range(p.getNumJoints(body, physicsClientId=cid)):
                info = p.getJointInfo(body, j, physicsClientId=cid)
                names[info[1].decode()] = (j, info[2], info[12].decode())
            dof_names = H.arm_joint_names(side) + H.finger_joint_names(side)
            movable = sorted(j for j, t, _ in names.values() if t != p.JOINT_FIXED)
            dofs = movable
            pos_of = {j: i for i, j in enumerate(dofs)}
            arm_idx = [pos_of[names[n][0]] for n in H.arm_joint_names(side)]
            finger_idx = [pos_of[names[n][0]] for n in H.finger_joint_names(side)]
            assert arm_idx == list(range(7)) and finger_idx == list(range(7, 22)), dof_names
            link_names = {v[2]: v[0] for v in names.values()}
            tcp = link_names[f'{side}_hand_tcp']
            hand_links = {i for n, i in link_names.items()
                          if n.startswith(f'{side}_') and ('palm' in n or '_link_' in n
                                                           and 'iiwa' not in n or 'tcp' in n)}
            # disable the default velocity motors: pure torque control
            p.setJointMotorControlArray(body, dofs, p.VELOCITY_CONTROL, forces=[0.0] * len(dofs),
                                        physicsClientId=cid)
            for j in range(-1, p.getNumJoints(body, physicsClientId=cid)):
                p.changeDynamics(body, j, linearDamping=0, angularDamping=0,
                                 physicsClientId=cid)
            self.arms[side] = Arm(side, cid, body, dofs, arm_idx, finger_idx, tcp, hand_links)
        self.joint_names = H.all_joint_names()
        self.objects = []

    # ------------------------------------------------------------------ kinematics helpers
    def ik(self, side, pos, orn, q_rest, iters=60, fingers=None):
        """Joint angles (7) putting the tcp at pos/orn, by damped least squares from q_rest
        with a null-space pull towards q_rest (deterministic; leaves the arm there)."""
        arm = self.arms[side]
        fingers = np.zeros(15) if fingers is None else np.asarray(fingers, float)
        q = np.asarray(q_rest, float).copy()
        pos, orn = np.asarray(pos, float), np.asarray(orn, float)
        full = np.zeros(22)
        full[7:] = fingers
        zeros = [0.0] * 22
        self.set_arm(side, q, fingers)
        for _ in range(iters):
            err = np.concatenate([pos - arm.x, rotvec_error(orn, arm.orn)])
            if np.linalg.norm(err) < 1e-7:
                break
            full[:7] = q
            jl, ja = p.calculateJacobian(arm.body, arm.tcp, [0, 0, 0], full.tolist(), zeros, zeros,
                                         physicsClientId=self.cid)
            J = np.vstack([np.asarray(jl)[:, :7], np.asarray(ja)[:, :7]])
            Jp = J.T @ np.linalg.inv(J @ J.T + 1e-6 * np.eye(6))
            dq = Jp @ err + 0.2 * (np.eye(7) - Jp @ J) @ (np.asarray(q_rest) - q)
            q = np.clip(q + np.clip(dq, -0.4, 0.4), -ARM_LIMITS, ARM_LIMITS)
            for i in range(7):
                p.resetJointState(arm.body, arm.dofs[i], float(q[i]), 0.0, physicsClientId=self.cid)
            ls = p.getLinkState(arm.body, arm.tcp, computeForwardKinematics=1,
                                physicsClientId=self.cid)
            arm.x, arm.orn = np.array(ls[4]), np.array(ls[5])
        self.set_arm(side, q, fingers)
        return q

    def set_arm(self, side, q_arm, q_fingers):
        arm = self.arms[side]
        q = np.zeros(22)
        q[arm.arm_idx] = q_arm
        q[arm.finger_idx] = q_fingers
        for i, j in enumerate(arm.dofs):
            p.resetJointState(arm.body, j, float(q[i]), 0.0, physicsClientId=self.cid)
        arm.reset_controller()
        arm.read()

    def contacts(self, body_a, body_b, links_a=None):
        """Real contacts (distance <= 0 and normal force > 0) between two bodies."""
        out = []
        for c in p.getContactPoints(body_a, body_b, physicsClientId=self.cid):
            if c[8] <= 0.0 and c[9] > 0.0 and (links_a is None or c[3] in links_a):
                out.append(c)
        return out

    def step_physics(self, n=SUBSTEPS, on_substep=None):
        for k in range(n):
            alpha = (k + 1) / n
            for arm in self.arms.values():
                arm.control(alpha)
            p.stepSimulation(physicsClientId=self.cid)
            if on_substep is not None:
                on_substep(k)
        for arm in self.arms.values():
            arm.read()

    def close(self):
        try:
            p.disconnect(physicsClientId=self.cid)
        except p.error:
            pass
