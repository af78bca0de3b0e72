"""Episode records -> rosbag2 bags (through ``star_ros.bags.BagWriter``) and labels.csv."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .record import (EPISODE_SLOT_NS, FIRST_STAMP_NS, PHASES, STEP_NS, TOPICS, EpisodeRecord,
                     run_episode)

__all__ = ['write_episode_bag', 'record_dataset', 'LABELS_FILE']

LABELS_FILE = 'labels.csv'
CONTACTS_FILE = 'contacts.csv'


class _Messages:
    """rosbags message constructors for the recorded types."""

    def __init__(self):
        from ...bags import typestore
        self.t = typestore().types

    def time(self, ns: int):
        return self.t['builtin_interfaces/msg/Time'](sec=int(ns // 1_000_000_000),
                                                     nanosec=int(ns % 1_000_000_000))

    def header(self, ns: int, frame: str = 'world'):
        return self.t['std_msgs/msg/Header'](stamp=self.time(ns), frame_id=frame)

    def vec(self, v):
        return self.t['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def pose(self, ns, xyz, quat):
        T = self.t
        return T['geometry_msgs/msg/PoseStamped'](
            header=self.header(ns),
            pose=T['geometry_msgs/msg/Pose'](
                position=T['geometry_msgs/msg/Point'](x=float(xyz[0]), y=float(xyz[1]),
                                                      z=float(xyz[2])),
                orientation=T['geometry_msgs/msg/Quaternion'](
                    x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3]))))

    def twist(self, ns, v):
        T = self.t
        return T['geometry_msgs/msg/TwistStamped'](
            header=self.header(ns, 'world'),
            twist=T['geometry_msgs/msg/Twist'](linear=self.vec(v), angular=self.vec((0, 0, 0))))

    def wrench(self, ns, f):
        T = self.t
        return T['geometry_msgs/msg/WrenchStamped'](
            header=self.header(ns, 'world'),
            wrench=T['geometry_msgs/msg/Wrench'](force=self.vec(f), torque=self.vec((0, 0, 0))))

    def joints(self, ns, names, pos, vel):
        return self.t['sensor_msgs/msg/JointState'](
            header=self.header(ns, ''), name=list(names),
            position=np.asarray(pos, dtype=np.float64), velocity=np.asarray(vel, dtype=np.float64),
            effort=np.zeros(0))

    def clock(self, ns):
        return self.t['rosgraph_msgs/msg/Clock'](clock=self.time(ns))

    def int32(self, v):
        return self.t['std_msgs/msg/Int32'](data=int(v))


def write_episode_bag(path: Path, rec: EpisodeRecord, t0_ns: int, storage: str = 'sqlite3'):
    """Write one episode; returns ``[(stamp_ns, phase name, contact)]`` per transition."""
    from ...bags import BagWriter
    msg = _Messages()
    labels = []
    with BagWriter(path, storage=storage) as bag:
        for topic, typ in TOPICS.items():
            bag.add_topic('/' + topic, typ)
        marker = iter(rec.marker)
        pending = next(marker, None)
        for k in range(len(rec.commands)):
            t = t0_ns + k * STEP_NS
            while pending is not None and t0_ns + pending[0] <= t:
                ts = t0_ns + pending[0]
                bag.write('/mocap/block_pose', ts, msg.pose(ts, pending[1], pending[2]))
                pending = next(marker, None)
            bag.write('/clock', t, msg.clock(t))
            bag.write('/joint_states', t, msg.joints(t, *rec.joints[k]))
            bag.write('/gripper_pose', t, msg.pose(t, *rec.gripper[k]))
            bag.write('/gripper_twist', t, msg.twist(t, rec.gripper_velocity[k]))
            bag.write('/finger_wrench', t, msg.wrench(t, rec.wrench[k]))
            bag.write('/cmd_vel', t, msg.twist(t, rec.commands[k]))
            if k < len(rec.phases):                 # the transition t_k -> t_k+1
                bag.write('/true_phase', t + STEP_NS, msg.int32(rec.phases[k]))
                labels.append((t, PHASES[rec.phases[k]], int(rec.contacts[k])))
        for offset, xyz, quat in ([pending] if pending else []) + list(marker):
            bag.write('/mocap/block_pose', t0_ns + offset, msg.pose(t0_ns + offset, xyz, quat))
    return labels


def _append_csv(path: Path, header, rows) -> None:
    new = not path.exists()
    with path.open('a', newline='') as f:
        w = csv.writer(f)
        if new:
            w.writerow(header)
        w.writerows(rows)


def record_dataset(outdir, n_episodes: int, seed: int = 0, storage: str = 'sqlite3',
                   first_index: int = 0) -> list[Path]:
    """Record ``n_episodes`` pushes into ``outdir/fetch_push_NNN`` bags plus ``labels.csv``
    (all episodes' transitions, appended) and ``dataset.json``; returns the bag paths."""
    from .sim import FetchSim
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    sim = FetchSim()
    bags, rows, entries = [], [], []
    for i in range(first_index, first_index + n_episodes):
        path = outdir / f'fetch_push_{i:03d}'
        if path.exists():
            raise FileExistsError(f'{path}: exists already; a bag is never overwritten')
        rec = run_episode(sim, seed, i)
        t0 = FIRST_STAMP_NS + i * EPISODE_SLOT_NS
        labels = write_episode_bag(path, rec, t0, storage)
        rows += labels
        bags.append(path)
        counts = {p: sum(1 for _, q, _ in labels if q == p) for p in PHASES}
        stuck = sum(1 for _, q, c in labels if c and q == 'free')
        entries.append(dict(bag=path.name, seed=int(seed), episode=i,
                            direction_rad=float(rec.direction), n_transitions=len(labels),
                            phase_counts=counts, stuck_steps=stuck))
    _append_csv(outdir / LABELS_FILE, ['stamp_ns', 'phase'], [r[:2] for r in rows])
    _append_csv(outdir / CONTACTS_FILE, ['stamp_ns', 'contact'], [(r[0], r[2]) for r in rows])
    index = outdir / 'dataset.json'
    old = json.loads(index.read_text())['episodes'] if index.exists() else []
    index.write_text(json.dumps({'robot': 'gymnasium-robotics FetchPush-v4 (MuJoCo)',
                                 'phases': list(PHASES), 'episodes': old + entries},
                                indent=1) + '\n')
    return bags
