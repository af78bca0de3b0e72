"""Record panda-gym's PandaPush-v3 (a Franka Panda in PyBullet, IK position control) into
rosbag2 bags with ROS conventions, as a user with their own robot would: with ``rosbags``
alone, no star_ros code.  One bag per episode, ground truth beside them in ``labels.csv``.

    python record.py OUT SEED        # OUT/train (16 episodes), OUT/test (8)

Topics (25 Hz, the control step of the environment: 20 PyBullet substeps of 2 ms):
``cmd_vel`` TwistStamped (the commanded end-effector velocity, m/s: the trigger), ``ee_pose``
PoseStamped and ``ee_twist`` TwistStamped (the end effector), ``object_pose`` PoseStamped (the
cube, as a marker would give it).  After the last action a zero command is sent: a step is
complete only when its next state is stamped.  Ground truth of step k: ``push`` if the cube
moved more than 0.5 mm during the step, else ``free`` (what a model of the cube can tell
apart; at the arm's reach limit a cube pushed at under 0.5 mm per step counts as ``free``).
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401  (registers the Panda environments)
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

TYPES = get_typestore(Stores.ROS2_JAZZY)
T = TYPES.types
DT = 0.04                  # s: one environment step
STEP_NS = 40_000_000
MAX_STEP = 0.05            # m: the end-effector displacement of an action of 1 (panda-gym)
MOVING_MM = 0.5            # mm per step: the cube moves (ground truth 'push')
CUBE_HALF = 0.02           # m
TOPICS = {'/cmd_vel': 'geometry_msgs/msg/TwistStamped', '/ee_pose': 'geometry_msgs/msg/PoseStamped',
          '/ee_twist': 'geometry_msgs/msg/TwistStamped',
          '/object_pose': 'geometry_msgs/msg/PoseStamped'}


def header(ns: int):
    stamp = T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)
    return T['std_msgs/msg/Header'](stamp=stamp, frame_id='panda_link0')


def vector(v):
    return T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def pose(ns: int, p):
    point = T['geometry_msgs/msg/Point'](x=float(p[0]), y=float(p[1]), z=float(p[2]))
    identity = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
    return T['geometry_msgs/msg/PoseStamped'](
        header=header(ns), pose=T['geometry_msgs/msg/Pose'](position=point, orientation=identity))


def twist(ns: int, v):
    return T['geometry_msgs/msg/TwistStamped'](
        header=header(ns), twist=T['geometry_msgs/msg/Twist'](linear=vector(v),
                                                              angular=vector([0, 0, 0])))


def plan_push(rng, cube, ee) -> list:
    """Waypoints (xyz, speed m/s): up, above a point behind the cube, down, push along a random
    direction, up."""
    th = rng.uniform(-np.pi, np.pi)
    d = np.array([np.cos(th), np.sin(th), 0.0])
    side = np.array([-d[1], d[0], 0.0])
    standoff = CUBE_HALF + rng.uniform(0.03, 0.06)
    start = cube - standoff * d + rng.uniform(-0.01, 0.01) * side
    start[2] = cube[2] + rng.uniform(-0.005, 0.005)
    end = start + (standoff - CUBE_HALF + rng.uniform(0.04, 0.12)) * d
    v_free, v_push = rng.uniform(0.15, 0.35), rng.uniform(0.05, 0.2)
    above = np.array([0.0, 0.0, 0.10])
    return [(np.array([ee[0], ee[1], 0.10]), v_free), (start * [1, 1, 0] + above, v_free),
            (start, v_free), (end, v_push), (end + [0, 0, 0.06], v_free)]


def run_episode(env, rng, seed: int):
    """(states (T+1, 18), commands (T, 3) m/s) of one scripted push."""
    obs = env.reset(seed=seed)[0]['observation']
    states, commands = [obs.copy()], []
    for target, speed in plan_push(rng, obs[6:9], obs[0:3]):
        for _ in range(200):
            ee = states[-1][0:3]
            if np.linalg.norm(target - ee) < 0.004:
                break
            v = (target - ee) / DT
            v *= min(1.0, speed / max(np.linalg.norm(v), 1e-12))
            action = np.clip(v * DT / MAX_STEP, -1, 1)
            obs = env.step(action.astype(np.float32))[0]['observation']
            commands.append(action * MAX_STEP / DT)
            states.append(obs.copy())
    return np.array(states), np.array(commands)


def write_bag(path: Path, states, commands, t0: int) -> list:
    """One bag; returns the labels [(stamp of the step's state, phase)] (its command is
    stamped 2 ns later: ``trainer --labels-file`` matches the nearest within half a step)."""
    labels = []
    with Writer(path, version=9) as writer:
        conns = {name: writer.add_connection(name, kind, typestore=TYPES)
                 for name, kind in TOPICS.items()}

        def put(name, msg, ns):
            writer.write(conns[name], ns, TYPES.serialize_cdr(msg, msg.__msgtype__))
        for k, s in enumerate(states):
            ns = t0 + k * STEP_NS
            put('/ee_pose', pose(ns, s[0:3]), ns)
            put('/ee_twist', twist(ns, s[3:6]), ns)
            put('/object_pose', pose(ns, s[6:9]), ns + 1)
            last = k == len(commands)       # the trailing zero command completes the last step
            put('/cmd_vel', twist(ns, np.zeros(3) if last else commands[k]), ns + 2)
            if not last:
                moved_mm = 1e3 * np.linalg.norm(states[k + 1][6:8] - s[6:8])
                labels.append((ns, 'push' if moved_mm > MOVING_MM else 'free'))
    return labels


def record(out: Path, n: int, seed: int, first: int = 0) -> None:
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make('PandaPush-v3')
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(first, first + n):
        states, commands = run_episode(env, rng, seed * 1000 + i)
        rows += write_bag(out / f'panda_push_{i:03d}', states, commands, 10**12 + i * 60 * 10**9)
    with open(out / 'labels.csv', 'w', newline='') as f:
        csv.writer(f).writerows([('stamp_ns', 'phase'), *rows])
    push = sum(phase == 'push' for _, phase in rows)
    print(f'panda: {n} episodes, {len(rows)} steps ({100 * push / len(rows):.1f} % push) -> {out}')


if __name__ == '__main__':
    root, seed = Path(sys.argv[1]), int(sys.argv[2])
    record(root / 'train', 16, seed)
    record(root / 'test', 8, seed, first=16)
