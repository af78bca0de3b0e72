"""Headless dataset mode: episodes straight to rosbag2 bags through ``star_ros.bags.BagWriter``.

``write_dataset(outdir, task, n_episodes, seed)`` writes ``<outdir>/<task>_<i:03d>/`` (one
rosbag2 bag per episode, absolute topic names, log time = sim stamp) with an
``episode_info.json`` inside each bag directory (seed, episode index, randomized physical
parameters, phase names and the ground-truth phase sequence) and ``<outdir>/dataset.json``
listing all episodes.  Episode ``i`` of seed ``s`` is simulated from
``numpy.random.default_rng([s, i])`` after restoring the scene's saved initial state, so it
is the same bag whatever else was simulated before in the process.  Episode ``i`` starts at
sim time ``1 s + i * EPISODE_SLOT`` (the clock jumps by far more than the 1 s episode gap).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from . import hand as H
from .messages import TOPICS, MessageFactory
from .policy import ZERO_ACTION, make_policy
from .scene import MODEL_DT
from .tasks import ACTION_NAMES, PHASE_NAMES, TASKS, Observation, Task, make_task

STEP_NS = int(round(MODEL_DT * 1e9))
EPISODE_SLOT_NS = 60 * 1_000_000_000
FIRST_STAMP_NS = 1_000_000_000

_TASKS: dict[str, Task] = {}


def get_task(name: str) -> Task:
    """The process-wide task (one pybullet client per task, reused across episodes)."""
    if name not in _TASKS:
        _TASKS[name] = make_task(name)
    return _TASKS[name]


def episode_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index)])


_EIG = H.eigengrasp_vector('right')
WRIST_JOINT = 'right_palm_joint'     # fixed joint between iiwa link 7 and the palm


def wrist_sensor(task: Task) -> tuple[int, int, int]:
    """(client, body, joint) of the right wrist's force/torque sensor, enabled (idempotent).

    Enable it before the episode's first physics step (``task.reset`` settles): pybullet
    computes a joint's reaction force only while its sensor is on."""
    sc = task.scene
    arm = sc.arms['right']
    key = (sc.cid, arm.body)
    joint = _WRIST_JOINTS.get(key)
    if joint is None:
        names = [p.getJointInfo(arm.body, j, physicsClientId=sc.cid)[1].decode()
                 for j in range(p.getNumJoints(arm.body, physicsClientId=sc.cid))]
        joint = names.index(WRIST_JOINT)
        p.enableJointForceTorqueSensor(arm.body, joint, True, physicsClientId=sc.cid)
        _WRIST_JOINTS[key] = joint
    return sc.cid, arm.body, joint


_WRIST_JOINTS: dict = {}


def wrist_wrench(task: Task) -> tuple:
    """(fx, fy, fz, tx, ty, tz) at the wrist after the last physics step: pybullet's reaction
    force of the palm joint, in the joint (palm) frame - what a wrist F/T sensor between
    flange and hand measures, the hand's weight included (N, N m; noise-free)."""
    cid, body, joint = wrist_sensor(task)
    return tuple(float(v) for v in p.getJointState(body, joint, physicsClientId=cid)[2])


def policy_view(task: Task, obs: Observation) -> dict:
    """The observed quantities the exploration policy may use (right hand synergy)."""
    return dict(synergy_torque=float(_EIG @ obs.finger_torque[15:]),
                synergy=float(_EIG @ obs.joint_position[29:44]),
                synergy_desired=float(_EIG @ obs.finger_desired[15:]))


@dataclass
class EpisodeRecord:
    task: str
    info: dict
    observations: list = field(default_factory=list)   # T+1 Observation
    wrenches: list = field(default_factory=list)       # T+1 wrist wrenches (wrist_wrench)
    actions: list = field(default_factory=list)        # T+1 (last = zero: the robot holds)
    phases: list = field(default_factory=list)         # T
    step_info: list = field(default_factory=list)      # T dicts (diagnostics)


def run_episode(task: Task, rng: np.random.Generator, max_steps: int | None = None) -> EpisodeRecord:
    """One episode driven by the exploration policy."""
    wrist_sensor(task)
    info = task.reset(rng)
    policy = make_policy(task.name, rng, max_steps)
    rec = EpisodeRecord(task.name, info)
    k = 0
    while True:
        obs = task.observe()
        rec.observations.append(obs)
        rec.wrenches.append(wrist_wrench(task))
        action = policy(k, policy_view(task, obs))
        if action is None:
            rec.actions.append(ZERO_ACTION)
            break
        rec.actions.append(tuple(float(a) for a in action))
        res = task.apply(action)
        rec.phases.append(int(res.phase))
        rec.step_info.append(res.info)
        k += 1
    return rec


def write_episode_bag(path: str | Path, rec: EpisodeRecord, t0_ns: int,
                      storage: str = 'sqlite3', factory: MessageFactory | None = None) -> Path:
    from ..bags import BagWriter
    factory = factory or MessageFactory.rosbags()
    path = Path(path)
    names = list(TOPICS)
    with BagWriter(path, storage=storage) as bag:
        for topic in names:
            bag.add_topic('/' + topic, TOPICS[topic])
        action_names = list(ACTION_NAMES[rec.task])
        for k, (obs, action) in enumerate(zip(rec.observations, rec.actions)):
            t = t0_ns + k * STEP_NS
            bag.write('/clock', t, factory.clock(t))
            for topic, msg in factory.state_messages(t, obs, rec.wrenches[k]):
                bag.write('/' + topic, t, msg)
            bag.write('/command', t, factory.command(t, action_names, action))
            if k < len(rec.phases):
                # published after the physics step, i.e. at sim time t_{k+1}
                bag.write('/true_phase', t + STEP_NS, factory.int32(rec.phases[k]))
    return path


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    return x


def _write_one(job) -> dict:
    outdir, task, seed, i, storage = job
    rec = run_episode(get_task(task), episode_rng(seed, i))
    t0 = FIRST_STAMP_NS + i * EPISODE_SLOT_NS
    bag = write_episode_bag(Path(outdir) / f'{task}_{i:03d}', rec, t0, storage)
    info = dict(task=task, seed=int(seed), episode=i,
                rng='numpy.random.default_rng([seed, episode])',
                start_stamp_ns=t0, step_ns=STEP_NS, n_transitions=len(rec.phases),
                phase_names=list(PHASE_NAMES[task]), true_phase=rec.phases,
                params=_jsonable(rec.info), storage=storage)
    (bag / 'episode_info.json').write_text(json.dumps(info, indent=1) + '\n')
    return dict(bag=bag.name, task=task, seed=int(seed), episode=i,
                n_transitions=len(rec.phases))


def _worker_init():
    _TASKS.clear()      # a forked worker builds its own physics client
    _WRIST_JOINTS.clear()


def _preload():
    """Import what every bag needs once, before forking (~0.1 s per worker otherwise)."""
    from ..bags import typestore
    typestore()
    import rosbags.rosbag2  # noqa: F401


def default_workers(n_episodes: int) -> int:
    import os
    n = min(os.cpu_count() or 1, 4)
    return n if n_episodes >= 2 * n and n > 1 else 1


def write_dataset(outdir: str | Path, task: str, n_episodes: int, seed: int = 0,
                  storage: str = 'sqlite3', first_index: int = 0,
                  workers: int | None = None) -> list[Path]:
    """Simulate ``n_episodes`` episodes of ``task`` and write one bag each; returns the bag paths.

    ``workers`` > 1 simulates episodes in forked processes (``None``: up to 4, one per CPU,
    when there are at least two episodes per worker; only from a single-threaded process);
    the bags are identical whatever the number of workers, since each episode depends only
    on ``(seed, index)``."""
    if task not in TASKS:
        raise ValueError(f'unknown task {task!r}; expected one of {TASKS}')
    if n_episodes < 0:
        raise ValueError(f'n_episodes must be >= 0, not {n_episodes}')
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    jobs = [(str(outdir), task, int(seed), i, storage)
            for i in range(first_index, first_index + n_episodes)]
    for job in jobs:
        bag = outdir / f'{task}_{job[3]:03d}'
        if bag.exists():
            raise FileExistsError(f'{bag}: exists already; a bag is never overwritten')
    workers = default_workers(n_episodes) if workers is None else max(1, int(workers))
    import multiprocessing as mp
    import threading
    # fork only from a single-threaded process (forking a process with threads, e.g. an
    # rclpy executor, can deadlock the child); otherwise simulate here, one after the other
    if workers > 1 and 'fork' in mp.get_all_start_methods() and threading.active_count() == 1:
        _preload()
        with mp.get_context('fork').Pool(workers, initializer=_worker_init) as pool:
            entries = pool.map(_write_one, jobs, chunksize=1)
    else:
        entries = [_write_one(job) for job in jobs]
    index_file = outdir / 'dataset.json'
    catalogue = json.loads(index_file.read_text()) if index_file.exists() else {'episodes': []}
    names = {e['bag'] for e in entries}
    catalogue['episodes'] = [e for e in catalogue['episodes'] if e['bag'] not in names] + entries
    index_file.write_text(json.dumps(catalogue, indent=1) + '\n')
    return [outdir / e['bag'] for e in entries]
