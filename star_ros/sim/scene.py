"""The pybullet scene: a table, two KUKA iiwa arms with five-finger hands, and the task object.

Arms are torque controlled (default motors disabled) by a task-space impedance controller:
``tau = J^T [K_p (x_d - x) - D_p v ; K_o e_o(R_d R^T) - D_o w] + N^T tau_posture + c(q, qd) + g(q)``
with the Coriolis/gravity term from ``calculateInverseDynamics``.  Fingers are in joint-space
impedance ``tau = K_f (q_d - q) - D_f qd + g_f(q)``: a blocked finger's torque rises with the
set-point.  One physics client per scene, ``p.DIRECT`` only; episodes restart from a saved
state (``restoreState``) so that an episode depends only on its own seed.

The controllers run at every physics step (the hot path): element-wise arithmetic on plain
floats, numpy only for the matrix products (the same operations in the same order as the
vectorized formula, so the torques are the same to the bit), and what does not change within
a model step (interpolation deltas, slerp angle) computed once per model step in ``plan``.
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
IK_CACHE_SIZE = 16    # IK solutions kept (Scene.ik)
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


def quat_from_axis_angle(axis, angle):
    axis = np.asarray(axis, float)
    s = math.sin(angle / 2)
    return np.array([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2)])


def rotvec_error(q_des, q_cur) -> tuple:
    """Rotation vector of q_des * q_cur^-1 (world frame); plain floats (hot path)."""
    ax, ay, az, aw = q_des
    bx, by, bz, bw = q_cur
    bx, by, bz = -bx, -by, -bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return 0.0, 0.0, 0.0
    k = 2.0 * math.atan2(s, w) / s
    return x * k, y * k, z * k


def yaw_of(q):
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


try:        # the gufunc behind np.linalg.solve, without its per-call checks (~6 us)
    from numpy.linalg._umath_linalg import solve as _gufunc_solve

    def _solve(a, b):
        return _gufunc_solve(a, b, signature='dd->d')
except ImportError:   # pragma: no cover - other numpy layouts
    _solve = np.linalg.solve

N_ARM, N_FINGER = 7, 15
N_DOF = N_ARM + N_FINGER      # DOF order of an arm body: 7 arm joints, then 15 finger joints
_ZEROS = [0.0] * N_DOF
_ORIGIN = [0.0, 0.0, 0.0]
_EYE7 = np.eye(N_ARM)
_REG6 = 1e-6 * np.eye(6)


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

    def finger_gains(self) -> tuple[list, list]:
        """Stiffness and damping of the 15 finger joints (thumb first)."""
        kt, dt = self.k_finger * self.thumb_scale, self.d_finger * self.thumb_scale
        return ([kt] * 3 + [self.k_finger] * 12, [dt] * 3 + [self.d_finger] * 12)


class _Slerp:
    """Slerp from quaternion ``a`` to ``b`` for interpolation factor t in [0, 1] (plain floats
    out); what does not depend on t is computed once, when the model step is planned."""

    def __init__(self, a: np.ndarray, b: np.ndarray):
        self.start, self.end = a.tolist(), b.tolist()     # t <= 0, t >= 1
        d = float(np.dot(a, b))
        if d < 0:                                         # the shorter way round
            b, d = -b, -d
        self.linear = d > 0.9995
        if self.linear:                                   # nearly equal: normalized lerp
            self.a, self.diff = a, b - a
        else:
            self.th = math.acos(d)
            self.sin_th = math.sin(self.th)
            self.al, self.bl = self.start, b.tolist()

    def __call__(self, t):
        if t <= 0:
            return self.start
        if t >= 1:
            return self.end
        if self.linear:
            r = self.a + t * self.diff
            return (r / math.sqrt(r.dot(r))).tolist()      # = r / np.linalg.norm(r)
        s1, s2, s = math.sin((1 - t) * self.th), math.sin(t * self.th), self.sin_th
        return [(s1 * a + s2 * b) / s for a, b in zip(self.al, self.bl)]


@dataclass(eq=False)
class Arm:
    """One iiwa arm with its hand: 22 movable joints, in DOF order the 7 arm joints then the
    15 finger joints (checked at load)."""
    side: str
    cid: int
    body: int
    dofs: list            # joint indices of the 22 movable joints (DOF order)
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
    # measurements at the end of the last model step (``read``) and the applied torques
    q: np.ndarray = None
    qd: np.ndarray = None
    x: np.ndarray = None
    orn: np.ndarray = None
    tau: list = None
    idle_every: int = 1   # > 1: an idle arm recomputes its torques every idle_every steps

    def __post_init__(self):
        self.reset_controller()

    def read(self):
        states = p.getJointStates(self.body, self.dofs, physicsClientId=self.cid)
        self.q = np.array([s[0] for s in states])
        self.qd = np.array([s[1] for s in states])
        ls = p.getLinkState(self.body, self.tcp, computeForwardKinematics=1,
                            physicsClientId=self.cid)
        self.x = np.array(ls[4])
        self.orn = np.array(ls[5])

    def reset_joints(self, q):
        """Put the 22 joints at ``q`` at rest (not through the physics)."""
        p.resetJointStatesMultiDof(self.body, self.dofs, [[float(v)] for v in q],
                                   [[0.0]] * len(self.dofs), physicsClientId=self.cid)

    def control(self, alpha: float):
        """Compute and apply the torques for interpolation factor ``alpha`` in [0, 1].

        The Jacobian and the null-space projector are refreshed every ``JAC_EVERY`` physics
        steps (they change little in 1/120 s); everything else every step.  Element-wise
        arithmetic on plain floats, numpy only for the matrix products (the same operations
        in the same order as the vectorized form, so the same torques to the bit)."""
        self._tick += 1
        if self.idle_every > 1 and self._tick % self.idle_every and self.tau is not None:
            # an idle arm (holding still, nothing to touch): torques refreshed less often
            p.setJointMotorControlArray(self.body, self.dofs, p.TORQUE_CONTROL,
                                        forces=self.tau, physicsClientId=self.cid)
            return
        g, cid, body = self.gains, self.cid, self.body
        states = p.getJointStates(body, self.dofs, physicsClientId=cid)
        q = [s[0] for s in states]
        qd = [s[1] for s in states]
        ls = p.getLinkState(body, self.tcp, computeForwardKinematics=1, physicsClientId=cid)
        # Coriolis + gravity
        bias = p.calculateInverseDynamics(body, q, qd, _ZEROS, physicsClientId=cid)
        if self._J is None or self._tick % JAC_EVERY == 0:
            jl, ja = p.calculateJacobian(body, self.tcp, _ORIGIN, q, _ZEROS, _ZEROS,
                                         physicsClientId=cid)
            J = np.array([r[:N_ARM] for r in jl] + [r[:N_ARM] for r in ja])
            JT = J.T.copy()
            # dynamically inconsistent null-space projector N = I - J^T (J J^T)^-1 J
            self._J, self._JT, self._N = J, JT, _EYE7 - JT @ _solve(J @ JT + _REG6, J)
        qda = qd[:N_ARM]
        vx, vy, vz, wx, wy, wz = (self._J @ np.array(qda)).tolist()
        # task-space wrench of the impedance, set-points interpolated over the model step
        x, (dx, dy, dz) = ls[4], self._dx
        x0 = self._x0
        kp, dp, ko, do = g.kp, g.dp, g.ko, g.do
        ex, ey, ez = rotvec_error(self._o1 if self._slerp is None else self._slerp(alpha), ls[5])
        F = np.array([kp * (x0[0] + alpha * dx - x[0]) - dp * vx,
                      kp * (x0[1] + alpha * dy - x[1]) - dp * vy,
                      kp * (x0[2] + alpha * dz - x[2]) - dp * vz,
                      ko * ex - do * wx, ko * ey - do * wy, ko * ez - do * wz])
        kn, dj = g.k_null, g.d_joint
        if self._q_rest_of is not self.q_rest:
            self._q_rest_of, self._q_rest = self.q_rest, self.q_rest.tolist()
        posture = np.array([kn * (r - v) for r, v in zip(self._q_rest, q)])
        tau = [a + b - dj * v + c for a, b, v, c in
               zip((self._JT @ F).tolist(), (self._N @ posture).tolist(), qda, bias)]
        if self._finger_key != (g.k_finger, g.d_finger, g.thumb_scale):
            self._finger_key = (g.k_finger, g.d_finger, g.thumb_scale)
            self._kf, self._df = g.finger_gains()
        tau += [kf * (f0 + alpha * df - v) - kd * w + c for kf, kd, f0, df, v, w, c in
                zip(self._kf, self._df, self._f0, self._dfd, q[N_ARM:], qd[N_ARM:],
                    bias[N_ARM:])]
        self.tau = tau
        p.setJointMotorControlArray(body, self.dofs, p.TORQUE_CONTROL, forces=tau,
                                    physicsClientId=cid)

    def reset_controller(self):
        self._J = None
        self._tick = -1
        self._finger_key = self._q_rest_of = None

    def hold(self, x, orn, fingers):
        """Hold still at the given set-points (both ends of the model step)."""
        self.x1, self.o1, self.f1 = (np.asarray(x, float), np.asarray(orn, float),
                                     np.asarray(fingers, float))
        self.keep()

    def keep(self):
        """The next model step keeps the current set-points."""
        self.plan(self.x1, self.o1, self.f1)

    def plan(self, x1, o1, f1):
        """Set-points for the next model step (from the current end set-points)."""
        self.x0, self.o0, self.f0 = self.x1, self.o1, self.f1
        self.x1, self.o1, self.f1 = (np.asarray(x1, float), np.asarray(o1, float),
                                     np.asarray(f1, float))
        # the per-model-step parts of the interpolation x0 + alpha (x1 - x0)
        self._x0, self._dx = self.x0.tolist(), (self.x1 - self.x0).tolist()
        self._f0, self._dfd = self.f0.tolist(), (self.f1 - self.f0).tolist()
        self._o1 = self.o1.tolist()
        self._slerp = None if self.o0 is self.o1 else _Slerp(self.o0, self.o1)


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
            dofs = sorted(j for j, t, _ in names.values() if t != p.JOINT_FIXED)
            # the controllers and observations rely on this DOF order
            assert dofs == [names[n][0] for n in dof_names], dof_names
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
            self.arms[side] = Arm(side, cid, body, dofs, tcp, hand_links)
        self._arm_list = tuple(self.arms.values())
        self._ik_cache = {}

    # ------------------------------------------------------------------ kinematics helpers
    def ik(self, side, pos, orn, q_rest, iters=60, fingers=None):
        """Joint angles (7) putting the tcp at pos/orn, by damped least squares from q_rest
        with a null-space pull towards q_rest (deterministic; leaves the arm there, at rest).

        A function of its arguments only, so the last few results are memoized (the idle and
        the holding arm start every episode from the same pose)."""
        arm = self.arms[side]
        fingers = np.zeros(N_FINGER) if fingers is None else np.asarray(fingers, float)
        q_rest = np.asarray(q_rest, float)
        pos, orn = np.asarray(pos, float), np.asarray(orn, float)
        key = (side, pos.tobytes(), orn.tobytes(), q_rest.tobytes(), fingers.tobytes(), iters)
        cache = self._ik_cache
        q = cache.pop(key, None)
        if q is None:
            q = self._ik_solve(arm, pos, orn, q_rest, iters, fingers)
            if len(cache) >= IK_CACHE_SIZE:
                cache.pop(next(iter(cache)))        # the least recently used
        cache[key] = q
        self.set_arm(side, q, fingers)
        return q.copy()

    def _ik_solve(self, arm, pos, orn, q_rest, iters, fingers):
        q = q_rest.copy()
        full = np.zeros(N_DOF)
        full[N_ARM:] = fingers
        self.set_arm(arm.side, q, fingers)
        x, o = arm.x, arm.orn
        for _ in range(iters):
            err = np.concatenate([pos - x, rotvec_error(orn, o)])
            if np.linalg.norm(err) < 1e-7:
                break
            full[:N_ARM] = q
            jl, ja = p.calculateJacobian(arm.body, arm.tcp, _ORIGIN, full.tolist(), _ZEROS, _ZEROS,
                                         physicsClientId=self.cid)
            J = np.vstack([np.asarray(jl)[:, :N_ARM], np.asarray(ja)[:, :N_ARM]])
            Jp = J.T @ np.linalg.inv(J @ J.T + _REG6)
            dq = Jp @ err + 0.2 * (_EYE7 - Jp @ J) @ (q_rest - q)
            q = np.clip(q + np.clip(dq, -0.4, 0.4), -ARM_LIMITS, ARM_LIMITS)
            p.resetJointStatesMultiDof(arm.body, arm.dofs[:N_ARM], [[v] for v in q.tolist()],
                                       [[0.0]] * N_ARM, physicsClientId=self.cid)
            ls = p.getLinkState(arm.body, arm.tcp, computeForwardKinematics=1,
                                physicsClientId=self.cid)
            x, o = np.array(ls[4]), np.array(ls[5])
        return q

    def set_arm(self, side, q_arm, q_fingers):
        """Put an arm at rest at the given joint angles (7 arm, 15 finger)."""
        arm = self.arms[side]
        arm.reset_joints(np.concatenate([q_arm, q_fingers]))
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
        arms, cid = self._arm_list, self.cid
        for k in range(n):
            alpha = (k + 1) / n
            for arm in arms:
                arm.control(alpha)
            p.stepSimulation(physicsClientId=cid)
            if on_substep is not None:
                on_substep(k)
        for arm in arms:
            arm.read()

    def close(self):
        try:
            p.disconnect(physicsClientId=self.cid)
        except p.error:
            pass
