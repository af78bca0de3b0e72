"""The trainer end to end on a fleet-sized data set (prints figures, asserts nothing).

Builds N bags (default 1,000) of one 50-step episode each of the tests' tiny task (two
states, one action, labels; test/ros_helpers.py's message factory and bag writer) in a
temporary directory, then times the stages of ``trainer`` on them:

- reading and assembling the bags, serial (one process) and in the trainer's pool of
  ``--threads`` processes (the same trajectories, checked), with a profile of the serial
  read (cProfile, the top functions by own time: where the reading time goes);
- EM (initialization and iterations) at 1 thread and at ``--threads`` threads (the same
  fit, checked);
- the whole trainer (``trainer.main``: read, fit, label alignment, model file, report).

The load is printed beside each figure (the machine may be shared).
Usage: .venv/bin/python bench/bench_trainer.py [--bags N] [--steps T] [--threads N]
"""
from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

from ros_helpers import (TINY_SPEC, TINY_TYPES, Factory, tiny_episode,  # noqa: E402
                         tiny_stream, write_bag)
from star_ros.model import StarModel  # noqa: E402
from star_ros.model.parallel import available_threads  # noqa: E402
from star_ros.nodes import trainer  # noqa: E402
from star_ros.evaluation import bag_pool as trainer_bags  # noqa: E402
from star_ros.evaluation import episodes  # noqa: E402
from star_ros.evaluation.bag_pool import read_bags  # noqa: E402


def load() -> str:
    return f'load {os.getloadavg()[0]:.1f}'


def cpu() -> float:
    t = os.times()        # the pool's workers are the forkserver's children: not counted
    return t.user + t.system


def write_bags(d: str, first: int, stop: int, steps: int) -> list:
    """Bags first..stop-1 (episode i from seed i), written by one process of the pool."""
    fac = Factory('rosbags')
    return [str(write_bag(Path(d) / f'bag{i:04d}', tiny_stream(
        [tiny_episode(np.random.default_rng(i), T=steps)], fac), TINY_TYPES))
        for i in range(first, stop)]


def build(d: Path, n_bags: int, steps: int, jobs: int):
    """(bag paths, spec path) of n_bags one-episode bags, written by ``jobs`` processes."""
    from concurrent.futures import ProcessPoolExecutor
    spec = d / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(TINY_SPEC))
    cuts = np.linspace(0, n_bags, 4 * jobs + 1).astype(int)
    with ProcessPoolExecutor(jobs) as pool:
        parts = pool.map(write_bags, [str(d)] * (len(cuts) - 1), cuts[:-1], cuts[1:],
                         [steps] * (len(cuts) - 1))
        bags = [Path(b) for part in parts for b in part]
    return bags, spec


def read_all(bags, spec, jobs):
    out = []
    for b, episodes, stats in read_bags(bags, str(spec), 2, False, jobs):
        if episodes is None:
            raise RuntimeError(stats)
        out.extend(episodes)
    return out


def profile_read(bags, spec, top: int = 12) -> str:
    prof = cProfile.Profile()
    prof.enable()
    read_all(bags, spec, 1)
    prof.disable()
    s = io.StringIO()
    pstats.Stats(prof, stream=s).strip_dirs().sort_stats('tottime').print_stats(top)
    lines = [ln for ln in s.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith('ncalls'))
    return '\n'.join('    ' + ln for ln in lines[start:start + top + 1])


def timed(fn):
    t0, c0 = time.perf_counter(), cpu()
    out = fn()
    return out, time.perf_counter() - t0, cpu() - c0


def fit(trajs, spec, threads):
    """The trainer's model of the tiny spec (2 phases, b_only, the spec's features)."""
    from star_ros.taskspec import load_task_spec
    return StarModel(2, dynamics='b_only', features=load_task_spec(spec).feature_spec(),
                     random_state=0, n_threads=threads).fit(trajs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--bags', type=int, default=1000)
    ap.add_argument('--steps', type=int, default=50)
    ap.add_argument('--threads', type=int, default=available_threads())
    args = ap.parse_args(argv)
    J = args.threads
    print(f'trainer end to end: {args.bags} bags of one {args.steps}-step episode, '
          f'{os.cpu_count()} CPUs, --threads {J}; {load()}')
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (bags, spec), t_build, _ = timed(lambda: build(d, args.bags, args.steps, J))
        size = sum(f.stat().st_size for b in bags for f in Path(b).iterdir()) / 2 ** 20
        print(f'  built {len(bags)} bags ({size:.1f} MiB) in {t_build:.1f} s; {load()}')
        pooled_read = trainer_bags.bag_bytes(bags) >= trainer_bags.POOL_MIN_BYTES
        print('  the trainer reads these in '
              + ('a pool' if pooled_read else 'one process (too few bytes for a pool)'))
        serial, t1, c1 = timed(lambda: read_all(bags, spec, 1))
        pooled, tj, cj = timed(lambda: read_all(bags, spec, J))
        same = all(np.array_equal(a.states, b.states) and np.array_equal(a.actions, b.actions)
                   for a, b in zip(serial, pooled)) and len(serial) == len(pooled)
        print(f'\n[read + assemble]  1 process {t1:6.2f} s (CPU {c1:6.2f} s), {J} processes '
              f'{tj:6.2f} s (CPU of this process {cj:6.2f} s): x{t1 / tj:.2f}; same trajectories: '
              f'{same}; {load()}')
        print(f'  profile of the serial read (cProfile, by own time):\n{profile_read(bags, spec)}')
        trajs = [(e.states, e.actions) for e in serial]
        for n in (1, J):                 # compile or load the kernels of this model first
            StarModel(2, dynamics='b_only', random_state=0, max_iter=1, n_threads=n).fit(trajs)
        m1, f1, fc1 = timed(lambda: fit(trajs, spec, 1))
        mj, fj, fcj = timed(lambda: fit(trajs, spec, J))
        p1, pj = m1.params_.arrays(), mj.params_.arrays()
        same = all(np.array_equal(p1[k], pj[k]) for k in p1)
        print(f'\n[EM]  {len(trajs)} trajectories, {sum(a.shape[0] for _, a in trajs)} '
              f'transitions, {m1.monitor_.n_iter} iterations: 1 thread {f1:6.2f} s (CPU '
              f'{fc1:6.2f}), {J} threads {fj:6.2f} s (CPU {fcj:6.2f}): x{f1 / fj:.2f}; '
              f'bit-identical fit: {same}; {load()}')
        out = d / 'model.npz'
        argv = [str(d), '--task', str(spec), '--out', str(out), '--threads', str(J), '--quiet']
        buf = io.StringIO()
        stdout, sys.stdout = sys.stdout, buf
        stages = {}

        def clocked(name, fn):
            def wrapper(*a, **kw):
                t0 = time.perf_counter()
                try:
                    return fn(*a, **kw)
                finally:
                    stages[name] = stages.get(name, 0.0) + time.perf_counter() - t0
            return wrapper
        # the trainer and `evaluate` read bags through evaluation.episodes (the shared reader)
        read_bags_, fit_ = episodes._read_bags, StarModel.fit
        episodes._read_bags = clocked('read', read_bags_)
        StarModel.fit = clocked('EM', fit_)
        try:
            rc, tt, tc = timed(lambda: trainer.main(argv))
        finally:
            sys.stdout = stdout
            episodes._read_bags, StarModel.fit = read_bags_, fit_
        how = f'{J} processes' if pooled_read else 'one process'
        print(f'\n[trainer]  whole run (read with {how}, fit with {J} threads, align '
              f'to labels, model file, report): {tt:6.2f} s (CPU {tc:6.2f} s), exit {rc}; '
              f'{load()}')
        rest = tt - stages['read'] - stages['EM']
        print(f'  split of this run: read + assemble {stages["read"]:6.2f} s '
              f'({stages["read"] / tt:.0%}), EM {stages["EM"]:6.2f} s ({stages["EM"] / tt:.0%}), '
              f'the rest (label alignment, accuracy, report, model file) {rest:6.2f} s '
              f'({rest / tt:.0%})')


if __name__ == '__main__':
    main()
