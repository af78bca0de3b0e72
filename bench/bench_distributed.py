"""Sharded EM on a 2-worker Dask cluster vs the single-process fit (prints figures).

10,000 synthetic trajectories (n=6, m=2, K=3, full STAR, 50 steps each: 500,000 transitions)
in 2 shards (one per worker, made there); both fits start from the same parameters and run the same
number of EM iterations.  Reported: wall time of the fits, the largest parameter difference,
and peak resident memory of the single process and of each worker (each worker holds only
its shards).  Skips with a message when Dask is not installed.  Usage:
    .venv/bin/python bench/bench_distributed.py [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SINGLE = r'''
import json, resource, sys, time
import numpy as np
from star_ros.model import StarModel, StarParams
from star_ros.training.shard import load_synthetic
args = json.loads(sys.argv[1])
trajs = [t for seed in range(args['shards']) for t in load_synthetic(seed, args['per_shard'], args['T'])[0]]
z = np.load(args['start'])
start = StarParams.create(kind='star', **{k: z[k] for k in z.files})
t0 = time.perf_counter()
m = StarModel(**args['options']).fit(trajs, init_params=start)
wall = time.perf_counter() - t0
np.savez(args['out'], **m.params_.arrays())
print(json.dumps({'wall': wall, 'n_iter': m.monitor_.n_iter,
                  'peak_mib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
'''


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='2,000 trajectories instead of 10,000')
    args = ap.parse_args(argv)
    try:
        import distributed  # noqa: F401
    except ImportError:
        print('bench_distributed: Dask distributed not installed (pip install "dask[distributed]"): skipped')
        return 0
    import tempfile
    import numpy as np
    from star_ros.model import StarModel
    from star_ros.training import fit_sharded
    from star_ros.training.dask_cluster import connect, make_shards, worker_peak_memory
    from star_ros.training.shard import load_synthetic

    shards, per_shard, T = 2, (1000 if args.quick else 5000), 50
    options = dict(n_phases=3, random_state=0, max_iter=6, tol=0.0)
    print(f'sharded EM benchmark ({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}): '
          f'{shards * per_shard} trajectories x {T} steps in {shards} shards, '
          f'{options["max_iter"]} EM iterations from the same start')
    start = StarModel(**options).initial_parameters(load_synthetic(0, 200, T)[0])
    with tempfile.TemporaryDirectory() as d:
        np.savez(Path(d) / 'start.npz', **start.arrays())
        job = {'shards': shards, 'per_shard': per_shard, 'T': T, 'options': options,
               'start': str(Path(d) / 'start.npz'), 'out': str(Path(d) / 'single.npz')}
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.run([sys.executable, '-c', SINGLE, json.dumps(job)], env=env,
                              capture_output=True, text=True, check=True)
        single = json.loads(proc.stdout.strip().splitlines()[-1])
        with np.load(job['out']) as z:
            single_params = {k: z[k] for k in z.files}
    print(f'  1 process : fit {single["wall"]:7.2f} s wall, {single["n_iter"]} iterations, '
          f'peak memory {single["peak_mib"]:7.1f} MiB')

    t0 = time.perf_counter()
    client = connect(workers=2)
    try:
        up = time.perf_counter() - t0
        t0 = time.perf_counter()
        handles = make_shards(client, 'synthetic', [(s, per_shard, T) for s in range(shards)],
                              StarModel(**options).get_params())
        made = time.perf_counter() - t0
        t0 = time.perf_counter()
        model = fit_sharded(StarModel(**options), handles, init_params=start)
        wall = time.perf_counter() - t0
        mem = worker_peak_memory(client)
    finally:
        client.close()
    diff = max(float(np.abs(v - single_params[k]).max()) for k, v in model.params_.arrays().items())
    print(f'  2 workers : fit {wall:7.2f} s wall ({wall / single["wall"]:.2f}x the single process), '
          f'{model.monitor_.n_iter} iterations; cluster start {up:.1f} s, shards made on the '
          f'workers {made:.1f} s')
    print('              peak memory per worker: ' + ', '.join(f'{v:7.1f} MiB' for v in mem.values()))
    print(f'  largest parameter difference sharded vs single process: {diff:.2e}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
