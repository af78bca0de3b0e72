"""Per-step planning time of the phase-aware MPC: vectorized rollouts vs the naive loop.

    PYTHONPATH=. python bench/bench_control.py [--samples 256] [--horizon 20] [--iterations 4]

One replanning step = ``iterations`` CEM rounds of ``samples`` rollouts of ``horizon`` steps.
The baseline, in the same process, scores the same candidates with the naive per-sample,
per-phase loop (star_ros.control.rollout_naive).  Parameters: a synthetic 3-phase STAR model
with the pushing task's sizes (n = 6 states, m = 2 actions, d = 4 features).
"""
import argparse
import time

import numpy as np

from star_ros.control import ModelRollout, rollout_naive
from star_ros.model.synthetic import make_params


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--samples', type=int, default=256)
    ap.add_argument('--horizon', type=int, default=20)
    ap.add_argument('--iterations', type=int, default=4)
    ap.add_argument('--repeats', type=int, default=5)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    rows = []
    for kind in ('star', 'arhmm'):
        p = make_params(n=6, m=2, K=3, kind=kind, rng=1)
        roll = ModelRollout(p)
        acts = rng.normal(0, 0.01, (args.samples, args.horizon, 2))
        s0, b0 = rng.normal(size=6), np.full(3, 1 / 3)
        np.testing.assert_allclose(roll.mixture(s0, b0, acts)[0], rollout_naive(p, s0, b0, acts)[0],
                                   rtol=1e-9, atol=1e-12)
        fast = best_of(lambda: [roll.mixture(s0, b0, acts) for _ in range(args.iterations)],
                       args.repeats)
        slow = best_of(lambda: [rollout_naive(p, s0, b0, acts) for _ in range(args.iterations)],
                       max(1, args.repeats // 2))
        sampled = best_of(lambda: [roll.sampled(s0, b0, np.repeat(acts, 4, 0), rng)
                                   for _ in range(args.iterations)], args.repeats)
        rows.append((kind, fast, sampled, slow))
    print(f'MPC step: {args.iterations} CEM iterations x {args.samples} samples x horizon '
          f'{args.horizon} (K=3, n=6, m=2)')
    for kind, fast, sampled, slow in rows:
        print(f'{kind:5s}: vectorized mixture {1e3 * fast:7.2f} ms/step | sampled x4 particles '
              f'{1e3 * sampled:7.2f} ms/step | naive loop {1e3 * slow:8.1f} ms/step | '
              f'speed-up {slow / fast:6.1f}x')


if __name__ == '__main__':
    main()
