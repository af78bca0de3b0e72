"""Helpers of the ROS-side tests: synthetic task streams, message factories, processes.

Messages are built three ways with the same field names: ``ns`` (SimpleNamespace: proves the
assembler is duck-typed), ``rosbags`` (dataclasses of the rosbags typestore, for bags) and
``rclpy`` (real message classes, for publishing).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PUSH = REPO / 'config' / 'push.yaml'
PY = sys.executable

# A small spec with one sensor topic, used for the DDS tests and the benchmark: fast to
# fit, and still two topics so the tolerance matching is exercised.
TINY_SPEC = {
    'task': 'tiny', 'version': 1,
    'step': {'trigger': 'command', 'tolerance': 0.02, 'episode_gap': 0.5},
    'topics': {'hand_pose': {'type': 'geometry_msgs/msg/PoseStamped'},
               'command': {'type': 'sensor_msgs/msg/JointState'}},
    'state': [{'name': 'x', 'topic': 'hand_pose', 'field': 'position.x'},
              {'name': 'y', 'topic': 'hand_pose', 'field': 'position.y'}],
    'action': [{'name': 'u', 'topic': 'command', 'field': 'position', 'joint': 'u'}],
    'features': [{'state': 'x'}, 'bias'],
    'labels': {'topic': 'true_phase', 'type': 'std_msgs/msg/Int32'},
    'model': {'n_phases': 2, 'dynamics': 'b_only', 'phase_names': ['slow', 'fast']},
}


def tiny_episode(rng, T=40, switch=None):
    """States (T+1, 2), actions (T, 1), labels (T,): x moves with gain 0.5 while x < 1, then 1.5."""
    s = np.zeros((T + 1, 2))
    a = rng.uniform(0.5, 1.5, size=(T, 1)) * 0.1
    lab = np.zeros(T, dtype=int)
    s[0] = [rng.uniform(0.0, 0.3), rng.normal()]
    for t in range(T):
        k = 0 if s[t, 0] < 1.0 else 1
        lab[t] = k
        gain = 0.5 if k == 0 else 1.5
        s[t + 1, 0] = s[t, 0] + gain * a[t, 0] * 10 * 0.1 + rng.normal(0, 0.003)
        s[t + 1, 1] = s[t, 1] + rng.normal(0, 0.003)
    return s, a, lab


class Factory:
    def __init__(self, kind: str):
        self.kind = kind
        if kind == 'rosbags':
            from star_ros.bags import typestore
            self.T = typestore().types
        elif kind == 'rclpy':
            from builtin_interfaces.msg import Time
            from geometry_msgs.msg import PoseStamped
            from sensor_msgs.msg import JointState
            from std_msgs.msg import Int32
            self.C = SimpleNamespace(Time=Time, PoseStamped=PoseStamped, JointState=JointState,
                                     Int32=Int32)

    def stamp(self, ns):
        sec, nsec = divmod(int(ns), 1_000_000_000)
        if self.kind == 'rosbags':
            return self.T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)
        if self.kind == 'rclpy':
            return self.C.Time(sec=sec, nanosec=nsec)
        return SimpleNamespace(sec=sec, nanosec=nsec)

    def header(self, ns, frame='world'):
        if self.kind == 'rosbags':
            return self.T['std_msgs/msg/Header'](stamp=self.stamp(ns), frame_id=frame)
        if self.kind == 'rclpy':
            from std_msgs.msg import Header
            return Header(stamp=self.stamp(ns), frame_id=frame)
        return SimpleNamespace(stamp=self.stamp(ns), frame_id=frame)

    def pose(self, ns, x=0.0, y=0.0, z=0.0, yaw=0.0, q=None):
        if q is None:
            q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
        if self.kind == 'rosbags':
            T = self.T
            return T['geometry_msgs/msg/PoseStamped'](
                header=self.header(ns), pose=T['geometry_msgs/msg/Pose'](
                    position=T['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=float(z)),
                    orientation=T['geometry_msgs/msg/Quaternion'](
                        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))))
        if self.kind == 'rclpy':
            m = self.C.PoseStamped()
            m.header = self.header(ns)
            m.pose.position.x, m.pose.position.y, m.pose.position.z = float(x), float(y), float(z)
            o = m.pose.orientation
            o.x, o.y, o.z, o.w = map(float, q)
            return m
        return SimpleNamespace(header=self.header(ns), pose=SimpleNamespace(
            position=SimpleNamespace(x=x, y=y, z=z),
            orientation=SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3])))

    def joints(self, ns, names, position=(), velocity=(), effort=()):
        if self.kind == 'rosbags':
            return self.T['sensor_msgs/msg/JointState'](
                header=self.header(ns, ''), name=list(names),
                position=np.asarray(position, dtype=np.float64),
                velocity=np.asarray(velocity, dtype=np.float64),
                effort=np.asarray(effort, dtype=np.float64))
        if self.kind == 'rclpy':
            m = self.C.JointState()
            m.header = self.header(ns, '')
            m.name = list(names)
            m.position = [float(v) for v in position]
            m.velocity = [float(v) for v in velocity]
            m.effort = [float(v) for v in effort]
            return m
        return SimpleNamespace(header=self.header(ns, ''), name=list(names),
                               position=list(position), velocity=list(velocity),
                               effort=list(effort))

    def int32(self, v):
        if self.kind == 'rosbags':
            return self.T['std_msgs/msg/Int32'](data=int(v))
        if self.kind == 'rclpy':
            return self.C.Int32(data=int(v))
        return SimpleNamespace(data=int(v))


def tiny_stream(episodes, factory: Factory, t0_ns=1_000_000_000, dt_ns=100_000_000,
                gap_ns=2_000_000_000, labels=True):
    """(topic, stamp_ns, msg) in simulator order for TINY_SPEC episodes (states, actions, labels)."""
    t = t0_ns
    for states, actions, lab in episodes:
        T = len(actions)
        for k in range(T + 1):
            yield 'hand_pose', t, factory.pose(t, x=states[k, 0], y=states[k, 1])
            u = actions[k, 0] if k < T else 0.0
            yield 'command', t, factory.joints(t, ['u'], position=[u])
            if labels and k < T:
                yield 'true_phase', t, factory.int32(lab[k])
            t += dt_ns
        t += gap_ns
    return t


def write_bag(path, stream, msgtypes, storage='sqlite3'):
    from star_ros.bags import BagWriter
    with BagWriter(path, storage=storage) as bag:
        for topic, mt in msgtypes.items():
            bag.add_topic('/' + topic, mt)
        for topic, ns, msg in stream:
            bag.write('/' + topic, ns, msg)
    return Path(path)


TINY_TYPES = {'hand_pose': 'geometry_msgs/msg/PoseStamped', 'command': 'sensor_msgs/msg/JointState',
              'true_phase': 'std_msgs/msg/Int32'}


# -- processes ---------------------------------------------------------------------------

def ros_env(tmp_path, domain=None, **extra):
    env = dict(os.environ)
    home = Path(tmp_path) / 'roshome'
    home.mkdir(parents=True, exist_ok=True)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_HOME=str(home),
               ROS_LOG_DIR=str(home / 'log'), PYTHONUNBUFFERED='1')
    if domain is not None:
        env['ROS_DOMAIN_ID'] = str(domain)
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    env.update({k: str(v) for k, v in extra.items()})
    return env


def start(args, env, **kw):
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, **kw)


def stop(proc, sig=signal.SIGINT, timeout=10.0):
    """SIGINT (or sig), wait, then SIGKILL the process group; returns (rc, out, err)."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out, err = proc.communicate()
    return proc.returncode, out, err


def wait_for(pred, timeout=10.0, interval=0.02):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(interval)
    return pred()
