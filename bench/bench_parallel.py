"""EM on several cores (prints figures, asserts nothing): the iteration at 1 and 2 threads.

Data as bench_model.py (n=6, m=2, K=3, full STAR, noise 1e-2): 500 x 200 steps and a
20,000-trajectory set (20,000 x 50).  For each: one EM iteration (E-step + M-step, from the
fit's start) at 1 and at 2 threads, interleaved rounds, the min over rounds with the load
beside it; the process CPU time (os.times: user + system) beside the wall time, which shows
the split of the work when other processes hold the cores; the numpy floor of bench_model.py
(the iteration's arithmetic as a few large numpy calls, one thread; the blocked path's
feature-major kernels go below it) and that floor per core; the speedup and the parallel
efficiency.  On 500 x 200 also: whole fits from one start, default fits (their set-up and
initialization included) and the iteration inside a fit.  The serial fraction is measured at 1 thread (thread
CPU time outside the parallel regions over the whole iteration) and the scaling to 16 cores
is written down from it as a model (Amdahl's law with the block granularity), not a
measurement.  With dynamax installed (the ``compare`` extra), its EM iteration on 500 x 200
runs in the same process (bench_dynamax.py's ARHMM set-up) for the ratio: its jitted step,
and its ``fit_em`` as called (which traces and compiles on every call: what a caller of
``fit_em`` sees); and on 200 x 200, the issue's set-up, its ``fit_em`` timed as the issue
timed it (calls of 2 iterations, per iteration: that reproduces the issue's 532 ms).

Usage: .venv/bin/python bench/bench_parallel.py [--quick] [--rounds N]
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from bench_model import NOISE, em_floor  # noqa: E402
from star_ros.model import StarModel, parallel, synthetic  # noqa: E402
from star_ros.model.data import as_trajectories, pack  # noqa: E402
from star_ros.model.threads import blas_threads  # noqa: E402
from star_ros.model.threadteam import polling_allowed  # noqa: E402


def load() -> float:
    return os.getloadavg()[0]


def cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def iterations(prob, params, n_iter: int):
    """[(wall s, process CPU s)] of n_iter EM iterations from ``params``."""
    out = []
    for _ in range(n_iter):
        t0, c0 = time.perf_counter(), cpu_seconds()
        post, _ = prob.e_step(params)
        params = prob.m_step(params, post)
        out.append((time.perf_counter() - t0, cpu_seconds() - c0))
    return out


def serial_fraction(prob, params, n_iter: int = 3) -> float:
    """Share of one thread's CPU time spent outside ThreadTeam.map (the serial part)."""
    inside = [0.0]
    team = prob.parallel.team            # the same team object for the whole measurement
    plain = team.map

    def timed(fn, items):
        c0 = time.thread_time()
        try:
            return plain(fn, items)
        finally:
            inside[0] += time.thread_time() - c0
    team.map = timed
    try:
        c0 = time.thread_time()
        iterations(prob, params, n_iter)
        total = time.thread_time() - c0
    finally:
        del team.map
    return 1.0 - inside[0] / total


def half_worker(n_seq: int, length: int, start_at: float, n_iter: int) -> None:
    """(``--half-worker``) one thread's EM iterations on the first ``n_seq`` sequences,
    started at the wall time ``start_at``; prints the min iteration in seconds."""
    trajs = dataset(n_seq, length)
    model = StarModel(3, random_state=0, max_iter=2, n_threads=1).fit(trajs)
    prob = StarModel(3, random_state=0, n_threads=1).em_problem(pack(as_trajectories(trajs)))
    with blas_threads():
        iterations(prob, model.initial_params_, 1)                 # warm
        time.sleep(max(0.0, start_at - time.time()))
        print(min(w for w, _ in iterations(prob, model.initial_params_, n_iter)))


def machine_ceiling(n_seq: int, length: int, n_iter: int = 8) -> tuple:
    """The second core's gain with no parallel overhead at all: the 1-thread iteration on
    half the sequences, alone and in two processes at the same time (separate interpreters:
    no GIL, no shared BLAS).  Returns (alone s, together s): one thread does both halves in
    2 * alone, two cores in together at best, so 2 * alone / together bounds the speedup of
    any 2-way split of this iteration on this machine."""
    def run(copies: int) -> float:
        start_at = time.time() + 6.0                # both warmed and waiting by then
        cmd = [sys.executable, __file__, '--half-worker', str(n_seq // 2), str(length),
               str(start_at), str(n_iter)]
        procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(copies)]
        return max(float(p.communicate()[0].split()[-1]) for p in procs)
    alone = min(run(1) for _ in range(2))
    together = min(run(2) for _ in range(2))
    return alone, together


def whole_fits(trajs, rounds: int, n_iter: int = 10) -> dict:
    """Per thread count, the min over rounds of a whole fit's time per EM iteration: n_iter
    iterations from the same start (tol 0 so every fit runs them all), monitor, reseeding
    checks and the Newton steps of later iterations included."""
    start = StarModel(3, random_state=0, max_iter=1, n_threads=1).fit(trajs).initial_params_
    out = {1: [], 2: []}
    for _ in range(rounds):
        for n in out:
            m = StarModel(3, random_state=0, max_iter=n_iter, tol=0.0, n_threads=n)
            t0 = time.perf_counter()
            m.fit(trajs, init_params=start)
            out[n].append((time.perf_counter() - t0) / m.monitor_.n_iter)
    return {n: min(v) for n, v in out.items()}


def default_fits(trajs, rounds: int) -> dict:
    """Per thread count, the min over rounds of (a default fit's wall time, its time until
    the first E-step returns: the set-up and the initialization, k-means and hard EM)."""
    out = {1: [], 2: []}
    for _ in range(rounds):
        for n in out:
            stamps = []
            t0 = time.perf_counter()
            StarModel(3, random_state=0, n_threads=n).fit(
                trajs, callback=lambda it, ll: stamps.append(time.perf_counter()))
            out[n].append((time.perf_counter() - t0, stamps[0] - t0))
    return {n: (min(w for w, _ in v), min(i for _, i in v)) for n, v in out.items()}


def inside_fits(trajs, rounds: int, n_iter: int = 20) -> dict:
    """Per thread count, the median and min wall time between two E-steps of a fit of n_iter
    iterations (the fit's own callback; the set-up and the first iteration left out): what
    an iteration costs where a user meets it, back to back on one problem."""
    start = StarModel(3, random_state=0, max_iter=1, n_threads=1).fit(trajs).initial_params_
    out = {1: [], 2: []}
    for _ in range(rounds):
        for n in out:
            stamps = []
            StarModel(3, random_state=0, max_iter=n_iter, tol=0.0, n_threads=n).fit(
                trajs, init_params=start, callback=lambda it, ll: stamps.append(
                    time.perf_counter()))
            out[n].extend(np.diff(stamps)[1:])
    return {n: (float(np.median(v)), float(np.min(v))) for n, v in out.items()}


def blas_from_threads(size: int = 200, reps: int = 60) -> float:
    """Speedup of two caller threads each running single-threaded OpenBLAS dgemms
    (size x size) over one thread running both shares: 2.0 if BLAS calls ran side by side."""
    from concurrent.futures import ThreadPoolExecutor
    rng = np.random.default_rng(0)
    A, B = rng.standard_normal((2, size, size)), rng.standard_normal((size, size))

    def run(i):
        for _ in range(reps):
            A[i] @ B
    with blas_threads(), ThreadPoolExecutor(1) as pool:
        run(0)
        t0 = time.perf_counter(); run(0); run(1); t1 = time.perf_counter()
        f = pool.submit(run, 1); run(0); f.result(); t2 = time.perf_counter()
    return (t1 - t0) / (t2 - t1)


def map_overhead(reps: int = 2000) -> dict:
    """Per hand-off of ``ThreadTeam`` (sleeping on locks, polling first): the wall
    time of a 2-thread map of two empty items, us (the median of 5 rounds)."""
    from star_ros.model.threadteam import ThreadTeam
    out = {}
    for label, poll in (('sleeping', False), ('polling', True)):
        t = ThreadTeam(2, poll=poll)
        try:
            t.map(lambda x: x, [0, 1])
            rounds = []
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(reps // 5):
                    t.map(lambda x: x, [0, 1])
                rounds.append((time.perf_counter() - t0) / (reps // 5))
            out[label] = 1e6 * float(np.median(rounds))
        finally:
            t.close()
    return out


def amdahl(f: float, n: int, blocks: int) -> float:
    """Speedup on n threads: serial share f, the parallel share in ``blocks`` equal blocks
    (a thread does ceil(blocks / n) of them)."""
    return 1.0 / (f + (1.0 - f) * math.ceil(blocks / n) / blocks)


def bench_set(name, trajs, rounds, n_iter):
    """Rows of one data set: per thread count the min wall / CPU of an iteration."""
    model = StarModel(3, random_state=0, max_iter=2, n_threads=1).fit(trajs)
    batch = pack(as_trajectories(trajs))
    probs = {n: StarModel(3, random_state=0, n_threads=n).em_problem(batch) for n in (1, 2)}
    probs['one piece'] = StarModel(3, random_state=0, n_threads=1).em_problem(batch)
    probs['one piece'].parallel = None                  # em.py's own path: no blocks
    start = model.initial_params_
    res = {n: [] for n in probs}
    loads = []
    with blas_threads():
        for prob in probs.values():                     # warm: caches, pages, threads
            iterations(prob, start, 1)
        for _ in range(rounds):
            for n, prob in probs.items():
                loads.append(load())
                res[n].extend(iterations(prob, start, n_iter))
        f = serial_fraction(probs[1], start)
        floor = em_floor(probs[1], start)
    B = len(probs[1].parallel.rows)
    print(f'\n[{name}]  N = {batch.n_samples} transitions, {B} blocks of '
          f'~{batch.n_samples // B} rows; load {min(loads):.1f}..{max(loads):.1f} during the rounds')
    best = {}
    for n, rows in res.items():
        if n == 'one piece':
            wall = min(w for w, _ in rows)
            print(f'  1 thread, one piece (em.py without blocks): iteration min '
                  f'{wall * 1e3:7.1f} ms, CPU {np.median([c for _, c in rows]) * 1e3:7.1f} ms '
                  f'(blocked 1 thread / one piece x{min(w for w, _ in res[1]) / wall:.2f})')
            continue
        wall = min(w for w, _ in rows)
        cpu = float(np.median([c for _, c in rows]))
        med_wall = float(np.median([w for w, _ in rows]))
        best[n] = wall
        print(f'  {n} thread{"s" if n > 1 else " "}: iteration min {wall * 1e3:7.1f} ms '
              f'(median {med_wall * 1e3:7.1f}), CPU {cpu * 1e3:7.1f} ms (CPU/wall '
              f'{cpu / med_wall:4.2f}); numpy floor per core {floor / n * 1e3:6.1f} ms '
              f'(x{wall / (floor / n):.1f})')
    s = best[1] / best[2]
    print(f'  speedup 1 -> 2 threads x{s:.2f} (efficiency {s / 2:.0%}; target x1.7)')
    print(f'  serial fraction at 1 thread (thread CPU outside the parallel regions): {f:.3f}')
    print('  model (Amdahl with the block granularity, not a measurement): '
          + ', '.join(f'{n} cores x{amdahl(f, n, B):.1f}' for n in (2, 4, 8, 16)))
    return best


def dynamax_row(trajs, rounds):
    """dynamax's EM iteration on ``trajs``: (its jitted EM step, min wall; its ``fit_em`` as
    called with FIT_EM_ITERATIONS iterations, wall per iteration with the tracing and
    compiling it does per call) or None (not installed)."""
    from bench_dynamax import dynamax_em, dynamax_fit_em, import_dynamax
    jx, why = import_dynamax()
    if jx is None:
        print(f'\n[dynamax]  skipped: {why}')
        return None
    arhmm = StarModel(3, transitions='arhmm', random_state=0, max_iter=2).fit(trajs)
    step = min(dynamax_em(jx, trajs, arhmm.initial_params_, 4)[1] for _ in range(rounds))
    fit_em = dynamax_fit_em(jx, trajs, arhmm.initial_params_, FIT_EM_ITERATIONS)[1]
    return step, fit_em / FIT_EM_ITERATIONS


#: dynamax's fit_em as called: the number of iterations of one call
FIT_EM_ITERATIONS = 11
#: the issue's figure (532 ms per iteration on 200 x 200) is reproduced by fit_em calls of
#: this many iterations, timed whole and divided by it (each call traces and compiles)
ISSUE_FIT_EM_ITERATIONS = 2


def dynamax_issue_protocol(trajs, calls: int = 2):
    """dynamax on ``trajs`` as the issue timed it: (its jitted step s, the min over ``calls``
    fit_em calls of ISSUE_FIT_EM_ITERATIONS iterations, per iteration s), or None."""
    from bench_dynamax import dynamax_em, dynamax_problem, import_dynamax
    jx, why = import_dynamax()
    if jx is None:
        return None
    jax = jx[0]
    arhmm = StarModel(3, transitions='arhmm', random_state=0, max_iter=2).fit(trajs)
    step = dynamax_em(jx, trajs, arhmm.initial_params_, 4)[1]
    model, props, carry, emissions, inputs = dynamax_problem(jx, trajs, arhmm.initial_params_)
    per_iteration = []
    for _ in range(calls):
        t0 = time.perf_counter()
        jax.block_until_ready(model.fit_em(carry[0], props, emissions, inputs,
                                           num_iters=ISSUE_FIT_EM_ITERATIONS, verbose=False))
        per_iteration.append((time.perf_counter() - t0) / ISSUE_FIT_EM_ITERATIONS)
    return step, min(per_iteration)


def dataset(n_seq: int, length: int):
    """The bench's STAR data (n=6, m=2, K=3, full dynamics): the first n_seq sequences."""
    p = synthetic.make_params(n=6, m=2, K=3, dynamics='full', noise=NOISE, rng=0)
    return synthetic.sample_dataset(p, n_seq, length, rng=1)[0]


def where_the_time_goes(trajs, rounds: int) -> dict:
    """Per thread count: the E-step, the M-step and the M-step's parts (the dynamics moments,
    the softmax regressions' value-and-gradient and Hessian evaluations over the row blocks,
    their set-up), mean ms over ``rounds`` iterations from the same start."""
    from star_ros.model.components import dynamics, softmax_regression as sr
    model = StarModel(3, random_state=0, max_iter=2, n_threads=1).fit(trajs)
    batch = pack(as_trajectories(trajs))
    probs = {n: StarModel(3, random_state=0, n_threads=n).em_problem(batch) for n in (1, 2)}
    acc: dict = {}

    def timed(fn, label):
        def run(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.perf_counter() - t
        return run
    patches = [(sr.BlockedSoftmaxTerms, 'value', 'softmax value+gradient'),
               (sr.BlockedSoftmaxTerms, 'hessian', 'softmax Hessian'),
               (sr.BlockedSoftmaxTerms, '__init__', 'softmax set-up'),
               (dynamics, 'blocked_moments', 'dynamics moments')]
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patches]
    out = {}
    try:
        for owner, name, label in patches:
            setattr(owner, name, timed(getattr(owner, name), label))
        with blas_threads():
            for n, prob in probs.items():
                start = model.initial_params_
                post, _ = prob.e_step(start)
                prob.m_step(start, post)                          # warm
                acc.clear()
                for _ in range(rounds):
                    t0 = time.perf_counter()
                    post, _ = prob.e_step(start)
                    t1 = time.perf_counter()
                    prob.m_step(start, post)
                    acc['E-step'] = acc.get('E-step', 0.0) + t1 - t0
                    acc['M-step'] = acc.get('M-step', 0.0) + time.perf_counter() - t1
                out[n] = {k: 1e3 * v / rounds for k, v in acc.items()}
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    return out


def main(argv=None):
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == '--half-worker':
        n_seq, length, start_at, n_iter = sys.argv[2:6]
        return half_worker(int(n_seq), int(length), float(start_at), int(n_iter))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer rounds')
    ap.add_argument('--rounds', type=int, default=None, help='interleaved rounds (default 5)')
    args = ap.parse_args(argv)
    rounds = args.rounds or (2 if args.quick else 5)
    print(f'EM on several cores  (numpy {np.__version__}, {os.cpu_count()} CPUs, affinity '
          f'{len(os.sched_getaffinity(0))}, default threads {parallel.available_threads()}, '
          f'load {load():.2f}; min over {rounds} rounds)')
    cost = map_overhead()
    print(f'handing the threads their runs (a 2-thread map of two empty items): '
          f'{cost["sleeping"]:.1f} us sleeping on locks, {cost["polling"]:.1f} us polling '
          f'first (polling by default here: {polling_allowed(2)}); load {load():.1f}')
    t500 = dataset(500, 200)
    best = bench_set('500 x 200', t500, rounds, 3)
    alone, together = machine_ceiling(500, 200)
    print(f'  the machine\'s ceiling (no parallel overhead): one thread on half the data '
          f'{alone * 1e3:.1f} ms alone, {together * 1e3:.1f} ms with a second process doing the '
          f'other half at the same time (x{together / alone:.2f} slower: shared caches and '
          f'memory bandwidth); so 2 cores can give at most x{2 * alone / together:.2f} '
          f'here, against x{best[1] / best[2]:.2f} measured; load {load():.1f}')
    fits = whole_fits(t500, max(1, rounds // 2))
    print(f'  whole fits (10 iterations from the same start): {fits[1] * 1e3:.1f} ms per '
          f'iteration at 1 thread, {fits[2] * 1e3:.1f} ms at 2: x{fits[1] / fits[2]:.2f}; '
          f'load {load():.1f}')
    whole = default_fits(t500, max(1, rounds // 2))
    print(f'  default fits (initialization included): {whole[1][0] * 1e3:.0f} ms at 1 thread, '
          f'{whole[2][0] * 1e3:.0f} ms at 2: x{whole[1][0] / whole[2][0]:.2f}; of which set-up '
          f'and initialization {whole[1][1] * 1e3:.0f} and {whole[2][1] * 1e3:.0f} ms; '
          f'load {load():.1f}')
    inside = inside_fits(t500, max(1, rounds // 2))
    print(f'  inside fits (20 iterations back to back, the first left out): median '
          f'{inside[1][0] * 1e3:.1f} ms at 1 thread, {inside[2][0] * 1e3:.1f} ms at 2: '
          f'x{inside[1][0] / inside[2][0]:.2f} (min {inside[1][1] * 1e3:.1f} and '
          f'{inside[2][1] * 1e3:.1f} ms); load {load():.1f}')
    print(f'  compute-bound reference of the moment: two threads each running 1-thread '
          f'OpenBLAS 200 x 200 dgemms x{blas_from_threads():.2f} (2.0 = side by side); '
          f'load {load():.1f}')
    parts = where_the_time_goes(t500, max(3, rounds))
    print('  where the time goes (ms per iteration, 1 thread -> 2 threads, speedup): ' + '; '.join(
        f'{k} {parts[1][k]:.1f} -> {parts[2][k]:.1f} x{parts[1][k] / parts[2][k]:.2f}'
        for k in parts[1]) + f'; load {load():.1f}')
    big = dataset(20000, 50)
    bench_set('20,000 x 50', big, max(2, rounds // 2), 2)
    d = dynamax_row(t500, max(1, rounds // 2))
    if d is not None:
        step, fit_em = d
        print(f'\n[dynamax]  LinearRegressionHMM (= ARHMM) EM iteration on 500 x 200: its jitted '
              f'step {step * 1e3:.1f} ms (XLA on every core); its fit_em as called, '
              f'{FIT_EM_ITERATIONS} iterations: {fit_em * 1e3:.1f} ms per iteration (it traces '
              f'and compiles per call); load {load():.1f}')
        print(f'  ratio dynamax / star_ros STAR (1 thread, 2 threads): against the jitted step '
              f'x{step / best[1]:.1f}, x{step / best[2]:.1f}; against fit_em as called '
              f'x{fit_em / best[1]:.1f}, x{fit_em / best[2]:.1f}   (target x18)')
        t200 = dataset(200, 200)
        ours = bench_set('200 x 200, the issue\'s set-up', t200, max(2, rounds // 2), 3)
        step200, issue = dynamax_issue_protocol(t200)
        print(f'  dynamax on 200 x 200: its jitted step {step200 * 1e3:.1f} ms; fit_em called '
              f'for {ISSUE_FIT_EM_ITERATIONS} iterations, per iteration {issue * 1e3:.0f} ms '
              f'(the issue\'s 532 ms: its protocol, mostly tracing and compiling); load {load():.1f}')
        print(f'  ratio dynamax / star_ros STAR on 200 x 200 (1 thread, 2 threads): against its '
              f'jitted step x{step200 / ours[1]:.1f}, x{step200 / ours[2]:.1f}; as the issue '
              f'timed it x{issue / ours[1]:.0f}, x{issue / ours[2]:.0f}   (target x18)')


if __name__ == '__main__':
    main()
