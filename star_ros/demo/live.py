"""The live part of the demo: the real nodes, in separate processes, over Fast DDS.

``sim`` plays a held-out pushing episode, ``estimator`` runs the trained STAR model on the
sim's topics, and ``recorder`` records the inputs, the ground truth and the estimator's
``phase`` output (star_ros/msg/PhaseEstimate) to a bag.  Afterwards the bag is
assembled exactly as the trainer does and the offline filter is run on that trajectory: the
node's posteriors must be the same.  The nodes are those of ``launch/sim_demo.launch.py``
(both take them from ``star_ros.nodes.graphs.sim_demo``); they are started with Popen here
because ``launch`` is not on the package registry.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from star_ros import bags as bagstore
from star_ros.assembler import trajectories_from_bag
from star_ros.nodes.runtime.sandbox import sandbox_env

from . import plots

LIVE_SEED_OFFSET = 5000      # held-out: the training/test bags use other seeds


def _node(spec, env: dict, log: Path) -> subprocess.Popen:
    """One node of ``star_ros.nodes.graphs`` as ``python -m`` (what ``ros2 run`` runs)."""
    return subprocess.Popen(spec.command(sys.executable), env=env, stdout=log.open('w'),
                            stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT (clean shutdown: the recorder closes its bag), then SIGKILL if it hangs."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return proc.returncode


def run_live(out: Path, push: dict, cfg, progress) -> dict:
    spec, star = push['spec'], push['star']
    model_file = out / 'models' / 'push_star.npz'
    bag = out / 'bags' / 'live'
    logs = out / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    env = sandbox_env()
    from star_ros.nodes.graphs import sim_demo
    nodes = {n.executable: n for n in sim_demo(
        str(model_file), task='push', seed=cfg.seed + LIVE_SEED_OFFSET, episodes=1,
        real_time_factor=2.0, bag=str(bag), task_spec=str(Path(spec.source)))}
    # all three at once, as the launch file starts them: the estimator subscribes to its
    # inputs once `phase` has matched the recorder, and the sim holds its first step until
    # its writers have matched the estimator's and the recorder's readers of every input
    # (graphs.sim_demo), so no message of the episode is lost to discovery
    procs = {name: _node(nodes[name], env, logs / f'{name}.log')
             for name in ('recorder', 'estimator', 'sim')}
    try:
        progress.info('sim, estimator and recorder started; the simulator plays a held-out '
                      'episode once the estimator and the recorder have matched')
        procs['sim'].wait(cfg.live_timeout)
        for name in ('estimator', 'recorder'):
            if procs[name].poll() is not None:
                raise RuntimeError(f'live demo: the {name} exited early (status '
                                   f'{procs[name].returncode}); see {logs / (name + ".log")}')
        time.sleep(1.0)    # let the last outputs reach the recorder
    finally:
        for name in ('sim', 'estimator'):
            if name in procs:
                _stop(procs[name])
        rc = _stop(procs['recorder'])
    if rc not in (0, None) or not (bag / 'metadata.yaml').exists():
        raise RuntimeError(f'live demo: the recorder did not close {bag} (exit {rc}); '
                           f'see {logs / "recorder.log"}')
    episodes = trajectories_from_bag(bag, spec)
    if len(episodes) != 1:
        raise RuntimeError(f'live demo: expected one episode in {bag}, found {len(episodes)}')
    episode = episodes[0]
    # PhaseEstimate: step 0 of the episode carries no posterior (no transition seen yet)
    online = np.array([np.asarray(m.msg.posterior, dtype=float)
                       for m in bagstore.read_messages(bag, topics=['phase']) if m.msg.step > 0])
    offline = star.filter((episode.states, episode.actions))
    n = min(len(online), len(offline))
    if n == 0:
        raise RuntimeError(f'live demo: no phase output recorded in {bag}; see {logs}')
    max_diff = float(np.max(np.abs(online[:n] - offline[:n])))
    # learned phase -> true phase, from the offline test segmentation (no peeking at this episode)
    from .evaluation import segmentation_scores
    permutation = segmentation_scores(star, push['test'])['permutation']
    labels = episode.labels[:n] if episode.labels is not None else None
    predicted = permutation[np.argmax(online[:n], axis=1)]
    accuracy = float(np.mean(predicted == labels)) if labels is not None else float('nan')
    plots.posterior_figure(online[:n], labels, star.phase_names, out / 'live_posterior.png',
                           'Live: estimator node posterior (filtered) vs simulator ground truth')
    progress.info(f'live: {n} steps, online accuracy {accuracy:.3f}, '
                  f'max |online - offline| = {max_diff:.2e}'
                  + (f'; {len(offline) - len(online)} of {len(offline)} steps NOT in the bag'
                     if len(online) != len(offline) else ''))
    return {'n_steps': n, 'online_accuracy': accuracy, 'max_abs_diff_to_offline': max_diff,
            'n_online_messages': int(len(online)), 'n_offline_steps': int(len(offline)),
            'bag': str(bag)}
