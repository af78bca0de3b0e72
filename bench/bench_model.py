"""Benchmark of the STAR model core (prints figures, asserts nothing).

Synthetic STAR data: n=6 states, m=2 actions, K=3 phases, phi(s) = [s, 1], full dynamics,
200-step sequences (star_ros.model.synthetic).  Reports filter_step time, forward-backward
time per 200 steps (single sequence and amortized over a batch), EM time per iteration and
whole-fit time for 50 and 500 sequences (in process, and start-up included in a fresh
interpreter), peak memory (tracemalloc), held-out log-likelihood of the fit vs the true
parameters, and a naive per-sequence reference implementation measured in the same process.

Timings are medians over repeats (the machine may be shared).  Usage:
    .venv/bin/python bench/bench_model.py [--quick]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from star_ros.model import StarModel, filter_init, filter_step, synthetic  # noqa: E402
from star_ros.model import inference as inf  # noqa: E402
from star_ros.model.data import as_trajectories, pack  # noqa: E402
from star_ros.model._blas import blas_threads  # noqa: E402

TARGETS = {'filter_step_us': 20.0, 'fb_ms_per_200': 0.1, 'em_iter_500_s': 0.1, 'fit_50_s': 2.0}


def med(ts):
    return float(np.median(ts))


def timeit(fn, repeat=7, number=1):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        ts.append((time.perf_counter() - t0) / number)
    return med(ts)


# ============================================================================ naive reference
class Naive:
    """Textbook per-sequence implementation: scipy logpdf per phase, log-space recursions
    with logsumexp per time step (the baseline)."""

    def __init__(self, p):
        self.p = p
        self.M, self.o = p.std_feature_map()

    def terms(self, s, a):
        p = self.p
        K, T = p.n_phases, a.shape[0]
        logE = np.empty((T, K))
        for k in range(K):
            mu = s[:-1] @ p.A[k].T + a @ p.B[k].T + p.c[k]
            logE[:, k] = multivariate_normal(np.zeros(p.n_state), p.Sigma[k]).logpdf(s[1:] - mu)
        phi = s[:-1] @ self.M + self.o
        logits = np.einsum('ijd,td->tij', p.W, phi)
        logP = logits - logsumexp(logits, axis=2, keepdims=True)
        l0 = phi[0] @ p.W0.T
        return logE, l0 - logsumexp(l0), logP

    def forward_backward(self, s, a):
        logE, log_pi, logP = self.terms(s, a)
        T, K = logE.shape
        la = np.empty((T, K))
        la[0] = log_pi + logE[0]
        for t in range(1, T):
            la[t] = logsumexp(la[t - 1][:, None] + logP[t], axis=0) + logE[t]
        lb = np.zeros((T, K))
        for t in range(T - 1, 0, -1):
            lb[t - 1] = logsumexp(logP[t] + (logE[t] + lb[t])[None, :], axis=1)
        ll = logsumexp(la[-1])
        gamma = np.exp(la + lb - ll)
        xi = np.exp(la[:-1, :, None] + logP[1:] + (logE[1:] + lb[1:])[:, None, :] - ll)
        return ll, gamma, xi

    def filter_step(self, state, s, a):
        """state = (k, log prior, s_prev, a_prev)."""
        p = self.p
        k, lprior, sp, ap = state
        K = p.n_phases
        phi = s @ self.M + self.o
        if k == 0:
            l0 = p.W0 @ phi
            lprior = l0 - logsumexp(l0)
            post = None
        else:
            le = np.array([multivariate_normal(p.A[j] @ sp + p.B[j] @ ap + p.c[j],
                                               p.Sigma[j]).logpdf(s) for j in range(K)])
            lpost = lprior + le
            lpost -= logsumexp(lpost)
            post = np.exp(lpost)
            logits = p.W @ phi
            logP = logits - logsumexp(logits, axis=1, keepdims=True)
            lprior = logsumexp(lpost[:, None] + logP, axis=0)
        w = np.exp(lprior)
        mus = np.array([p.A[j] @ s + p.B[j] @ a + p.c[j] for j in range(K)])
        mean = w @ mus
        cov = sum(w[j] * (p.Sigma[j] + np.outer(mus[j] - mean, mus[j] - mean)) for j in range(K))
        return (k + 1, lprior, s, a), post, mean, cov


# ============================================================================ sections
def bench_filter_step(p, traj, repeat):
    s, a = traj
    T = a.shape[0]
    ts, ts_cov = [], []
    for _ in range(repeat):
        fs = filter_init(p)
        t0 = time.perf_counter()
        for k in range(T):
            fs = filter_step(p, fs, s[k], a[k]).state
        ts.append((time.perf_counter() - t0) / T)
        fs = filter_init(p)
        t0 = time.perf_counter()
        for k in range(T):
            r = filter_step(p, fs, s[k], a[k])
            r.predicted_cov
            fs = r.state
        ts_cov.append((time.perf_counter() - t0) / T)
    nv = Naive(p)
    tn = []
    for _ in range(max(2, repeat // 5)):
        st = (0, None, None, None)
        t0 = time.perf_counter()
        for k in range(T):
            st = nv.filter_step(st, s[k], a[k])[0]
        tn.append((time.perf_counter() - t0) / T)
    return med(ts) * 1e6, med(ts_cov) * 1e6, med(tn) * 1e6, min(ts) * 1e6


def terms_for(p, batch):
    S = batch.n_seq
    log_E = inf.emission_log_likelihoods(p, batch.states, batch.actions, batch.next_states)
    log_pi = inf.initial_log_probs(p, batch.states[:S])
    trans = inf.transition_probs(p, batch.states[S:])
    return log_pi, trans, log_E


def bench_forward_backward(p, trajs, repeat):
    one = pack(as_trajectories(trajs[:1]))
    many = pack(as_trajectories(trajs))
    S = many.n_seq
    out = {}
    t1 = terms_for(p, one)
    out['single_recursion_ms'] = timeit(lambda: inf.posterior(one, *t1), repeat) * 1e3
    out['single_total_ms'] = timeit(lambda: inf.posterior(one, *terms_for(p, one)), repeat) * 1e3
    tm = terms_for(p, many)
    out['batch_recursion_ms_per_seq'] = timeit(lambda: inf.posterior(many, *tm), repeat) * 1e3 / S
    out['batch_total_ms_per_seq'] = timeit(lambda: inf.posterior(many, *terms_for(p, many)),
                                           repeat) * 1e3 / S
    nv = Naive(p)
    n_naive = min(20, len(trajs))
    out['naive_ms_per_seq'] = timeit(lambda: [nv.forward_backward(*t) for t in trajs[:n_naive]],
                                     max(2, repeat // 3)) * 1e3 / n_naive
    # agreement with the naive reference
    post = inf.posterior(one, *t1)
    ll, gamma, _ = nv.forward_backward(*trajs[0])
    out['max_abs_diff_vs_naive'] = float(max(abs(post.log_likelihood[0] - ll),
                                             np.abs(post.gamma - gamma).max()))
    return out


def bench_fit(trajs, repeat_fit, **kw):
    """In-process fit; per-iteration times from the callback (one E-step + one M-step)."""
    fit_ts, fit_cpu, iter_ts, n_iters = [], [], [], []
    model = None
    for r in range(repeat_fit):
        stamps = []
        t0, c0 = time.perf_counter(), time.process_time()
        model = StarModel(3, random_state=r, **kw).fit(
            trajs, callback=lambda it, ll: stamps.append(time.perf_counter()))
        fit_ts.append(time.perf_counter() - t0)
        fit_cpu.append(time.process_time() - c0)
        if len(stamps) > 1:
            iter_ts.extend(np.diff(stamps))
        n_iters.append(model.monitor_.n_iter)
    return (model, med(fit_ts), med(fit_cpu), (med(iter_ts) if iter_ts else float('nan')),
            n_iters)


def bench_em_iteration(trajs, model, repeat):
    """Warm EM iterations (E-step + M-step) from the fitted parameters."""
    batch = pack(as_trajectories(trajs))
    prob = model._problem(batch)
    params = model.params_
    ts, te, tc = [], [], []
    with blas_threads():
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            post, _ = prob.e_step(params)
            t1 = time.perf_counter()
            params = prob.m_step(params, post)
            ts.append(time.perf_counter() - t0)
            tc.append(time.process_time() - c0)
            te.append(t1 - t0)
    return med(ts), med(te), med(tc), min(ts)


def fit_in_fresh_interpreter(trajs, repeat):
    """Wall time of `python -c 'import star_ros.model; load data; fit'` (start-up included)."""
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / 'data.npz'
        arrays = {}
        for i, (s, a) in enumerate(trajs):
            arrays[f's{i}'] = s
            arrays[f'a{i}'] = a
        np.savez(f, **arrays)
        code = (
            'import time; t0 = time.perf_counter()\n'
            'import numpy as np\n'
            'from star_ros.model import StarModel\n'
            't1 = time.perf_counter()\n'
            f'z = np.load({str(f)!r})\n'
            f'trajs = [(z[f"s{{i}}"], z[f"a{{i}}"]) for i in range({len(trajs)})]\n'
            't2 = time.perf_counter()\n'
            'm = StarModel(3, random_state=0).fit(trajs)\n'
            't3 = time.perf_counter()\n'
            'print(t1 - t0, t3 - t2, m.monitor_.n_iter)\n')
        walls, imports, fits = [], [], []
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                                 env=env, check=True).stdout.split()
            walls.append(time.perf_counter() - t0)
            imports.append(float(out[0]))
            fits.append(float(out[1]))
        return med(walls), med(imports), med(fits)


def peak_memory(trajs):
    tracemalloc.start()
    StarModel(3, random_state=0).fit(trajs)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2 ** 20


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer repeats')
    args = ap.parse_args(argv)
    R = 3 if args.quick else 7
    print(f'star_ros.model benchmark  (numpy {np.__version__}, {os.cpu_count()} CPUs, '
          f'load {os.getloadavg()[0]:.2f}; medians of repeats)')
    p = synthetic.make_params(n=6, m=2, K=3, dynamics='full', rng=0)
    train500, lab500 = synthetic.sample_dataset(p, 500, 200, rng=1)
    train50 = train500[:50]
    test, _ = synthetic.sample_dataset(p, 50, 200, rng=2)
    print('data: n=6, m=2, K=3, phi=[s, 1], full STAR, 200-step sequences')

    us, us_cov, us_naive, us_min = bench_filter_step(p, train500[0], 10 * R)
    print('\n[filter_step]  per message (200-step episode)')
    print(f'  filter_step                     {us:8.1f} us   (min {us_min:.1f}; target <= {TARGETS["filter_step_us"]:.0f} us)')
    print(f'  filter_step + predicted_cov     {us_cov:8.1f} us   (covariance is computed on access)')
    print(f'  naive reference                 {us_naive:8.1f} us   (x{us_naive / us:.0f})')

    with blas_threads():
        fb = bench_forward_backward(p, train500, R)
    print('\n[forward-backward]  smoothed + pairwise marginals, per 200 steps')
    print(f'  single sequence, recursion      {fb["single_recursion_ms"]:8.3f} ms')
    print(f'  single sequence, incl. terms    {fb["single_total_ms"]:8.3f} ms')
    print(f'  batch of 500, recursion         {fb["batch_recursion_ms_per_seq"]:8.3f} ms / seq (amortized)')
    print(f'  batch of 500, incl. terms       {fb["batch_total_ms_per_seq"]:8.3f} ms / seq (amortized)'
          f'   (target <= {TARGETS["fb_ms_per_200"]} ms)')
    print(f'  naive reference                 {fb["naive_ms_per_seq"]:8.3f} ms / seq '
          f'(x{fb["naive_ms_per_seq"] / fb["batch_total_ms_per_seq"]:.0f} vs batch, '
          f'x{fb["naive_ms_per_seq"] / fb["single_total_ms"]:.0f} vs single)')
    print(f'  max |difference| vs naive       {fb["max_abs_diff_vs_naive"]:.2e}')

    print('\n[EM]  default settings (init=kmeans, tol=1e-5 per transition)')
    true_model = StarModel.from_params(p)
    n_test = sum(a.shape[0] for _, a in test)
    for name, tr, rep in (('50', train50, R), ('500', train500, max(2, R // 2))):
        model, fit_s, fit_c, it_s, n_it = bench_fit(tr, rep)
        warm, estep, warm_cpu, warm_min = bench_em_iteration(tr, model, 3 * R)
        gap = (true_model.score(test) - model.score(test)) / n_test
        print(f'  {name:>3} sequences: fit {fit_s:7.3f} s wall, {fit_c:7.3f} s CPU '
              f'({np.median(n_it):.0f} iterations after the k-means/segment-and-regress init)')
        print(f'       EM iteration: {it_s * 1e3:7.1f} ms during fit; warm {warm * 1e3:7.1f} ms wall '
              f'(min {warm_min * 1e3:6.1f}), {warm_cpu * 1e3:7.1f} ms CPU; E-step {estep * 1e3:6.1f} ms')
        print(f'       held-out log-lik per transition: fit {model.score(test) / n_test:9.4f}, '
              f'true {true_model.score(test) / n_test:9.4f}  (gap {gap:+.4f} nats)')
        if name == '500':
            print(f'       (target: EM iteration on 500 sequences <= {TARGETS["em_iter_500_s"]} s)')
            nv = Naive(p)
            t0 = time.perf_counter()
            for t in tr[:20]:
                nv.forward_backward(*t)
            naive_estep = (time.perf_counter() - t0) / 20 * len(tr)
            print(f'       naive per-sequence E-step, 500 sequences: {naive_estep:6.2f} s '
                  f'(extrapolated from 20; x{naive_estep / estep:.0f} vs batched E-step)')

    wall, imp, fit = fit_in_fresh_interpreter(train50, R)
    print(f'\n[start-up]  fresh interpreter, 50 sequences: wall {wall:6.3f} s '
          f'(import {imp:5.3f} s, fit {fit:5.3f} s)   (target <= {TARGETS["fit_50_s"]} s)')

    mb = peak_memory(train500)
    print(f'\n[memory]  peak traced allocation during the 500-sequence fit: {mb:7.1f} MiB')


if __name__ == '__main__':
    main()
