"""Simulator benchmark: physics steps/s of the full two-arm scene, episodes/s per task, and the
time to write the dataset of the paper (20 pushing + 15 pepper-mill episodes) as rosbag2 bags.
Prints figures; asserts nothing.

    .venv/bin/python bench/bench_sim.py [--workers N]
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from star_ros.sim.dataset import (default_workers, episode_rng, get_task,  # noqa: E402
                                  run_episode, write_dataset)
from star_ros.sim.scene import PHYSICS_HZ, SUBSTEPS  # noqa: E402


def physics_rate(task_name, n_model_steps=40):
    task = get_task(task_name)
    task.reset(episode_rng(0, 0))
    t = time.perf_counter()
    for _ in range(n_model_steps):
        task.scene.arms['right'].plan(task.scene.arms['right'].x1, task.scene.arms['right'].o1,
                                      task.scene.arms['right'].f1)
        task.scene.step_physics(SUBSTEPS)
    return n_model_steps * SUBSTEPS / (time.perf_counter() - t)


def episode_rate(task_name, n=5):
    task = get_task(task_name)
    t = time.perf_counter()
    steps = 0
    for i in range(n):
        steps += len(run_episode(task, episode_rng(1, i)).phases)
    dt = time.perf_counter() - t
    return n / dt, steps / dt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--workers', type=int, default=None)
    args = ap.parse_args()
    print(f'cpus: {os.cpu_count()}, physics {PHYSICS_HZ} Hz, {SUBSTEPS} physics steps per '
          f'0.1 s model step, 44 joints (2 x 7 arm + 2 x 15 finger), impedance control in Python')
    for name in ('push', 'mill'):
        print(f'{name}: physics steps/s (both arms controlled, {name} scene): '
              f'{physics_rate(name):.0f}')
        eps, steps = episode_rate(name)
        print(f'{name}: {eps:.2f} episodes/s, {steps:.0f} model steps/s (one process)')
    for workers in ([1, args.workers or default_workers(20)] if (args.workers or default_workers(20)) > 1
                    else [1]):
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            write_dataset(d, 'push', 20, seed=0, workers=workers)
            t_push = time.perf_counter() - t
            t = time.perf_counter()
            write_dataset(d, 'mill', 15, seed=0, workers=workers)
            t_mill = time.perf_counter() - t
        print(f'dataset 20 push + 15 mill bags, workers={workers}: {t_push + t_mill:.2f} s '
              f'(push {t_push:.2f} s, mill {t_mill:.2f} s)')


if __name__ == '__main__':
    main()
