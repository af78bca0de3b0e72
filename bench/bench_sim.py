"""Simulator benchmark: physics steps/s of the full two-arm scene, episodes/s per task, and the
time to write the dataset of the paper (20 pushing + 15 pepper-mill episodes) as rosbag2 bags.
Prints figures; asserts nothing.  Besides wall time it prints the CPU time (worker processes
included), which says more than the wall time on a machine shared with other jobs.

    .venv/bin/python bench/bench_sim.py [--workers N]
"""
import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from star_ros.sim.dataset import (default_workers, episode_rng, get_task,  # noqa: E402
                                  run_episode, write_dataset)
from star_ros.sim.scene import PHYSICS_HZ, SUBSTEPS  # noqa: E402


def cpu_time():
    """CPU seconds of this process and of its finished children (the dataset workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class Timer:
    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), cpu_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.wall, cpu_time() - self.cpu


def physics_rate(task_name, n_model_steps=40):
    """Physics steps per wall / CPU second with both arms controlled, holding their pose."""
    task = get_task(task_name)
    task.reset(episode_rng(0, 0))
    arms = task.scene.arms.values()
    with Timer() as t:
        for _ in range(n_model_steps):
            for arm in arms:
                arm.keep()
            task.scene.step_physics(SUBSTEPS)
    n = n_model_steps * SUBSTEPS
    return n / t.wall, n / t.cpu


def episode_rate(task_name, n=5):
    task = get_task(task_name)
    steps = 0
    with Timer() as t:
        for i in range(n):
            steps += len(run_episode(task, episode_rng(1, i)).phases)
    return n / t.wall, steps / t.wall, n / t.cpu


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--workers', type=int, default=None)
    args = ap.parse_args()
    print(f'cpus: {os.cpu_count()}, physics {PHYSICS_HZ} Hz, {SUBSTEPS} physics steps per '
          f'0.1 s model step, 44 joints (2 x 7 arm + 2 x 15 finger), impedance control in Python')
    for name in ('push', 'mill'):
        wall, cpu = physics_rate(name)
        print(f'{name}: physics steps/s (both arms controlled, {name} scene): {wall:.0f} '
              f'(per CPU second: {cpu:.0f})')
        eps, steps, eps_cpu = episode_rate(name)
        print(f'{name}: {eps:.2f} episodes/s, {steps:.0f} model steps/s (one process; '
              f'{eps_cpu:.2f} episodes per CPU second)')
    workers = args.workers or default_workers(20)
    for w in ([1, workers] if workers > 1 else [1]):
        with tempfile.TemporaryDirectory() as d:
            with Timer() as tp:
                write_dataset(d, 'push', 20, seed=0, workers=w)
            with Timer() as tm:
                write_dataset(d, 'mill', 15, seed=0, workers=w)
        print(f'dataset 20 push + 15 mill bags, workers={w}: {tp.wall + tm.wall:.2f} s '
              f'(push {tp.wall:.2f} s, mill {tm.wall:.2f} s; CPU {tp.cpu + tm.cpu:.2f} s)')


if __name__ == '__main__':
    main()
