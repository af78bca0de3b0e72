"""Benchmark of the STAR model core (prints figures, asserts nothing).

Synthetic STAR data: n=6 states, m=2 actions, K=3 phases, phi(s) = [s, 1], full dynamics,
200-step sequences (star_ros.model.synthetic, noise 1e-2: EM needs 10-13 iterations).  Every
figure comes with a baseline measured in the same process: a naive per-sequence reference
(scipy logpdf + logsumexp recursions), hmmlearn's compiled recursions when hmmlearn is
installed (optional, ``pip install hmmlearn``), and for the EM iteration a floor: the same
arithmetic as a handful of large numpy operations without any per-step Python.  Reported:
the online filter step, single-sequence forward-backward / filter / Viterbi, the batched
E-step, one EM iteration (E + M) on 500 sequences, whole fits, the initialization of one
20,000-step sequence against the same data in 100 pieces, start-up, peak memory.

Timings are medians over repeats, wall and CPU (the machine may be shared: the load is
printed).  Usage:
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

from star_ros.model import OnlineFilter, StarModel, filter_init, filter_step, synthetic  # noqa: E402
from star_ros.model import hmm  # noqa: E402
from star_ros.model import inference as inf  # noqa: E402
from star_ros.model.data import as_trajectories, pack  # noqa: E402
from star_ros.model.threads import blas_threads  # noqa: E402

TARGETS = {'filter_step_us': 10.0, 'fb_ms_per_200': 0.1, 'em_iter_500_s': 0.1, 'fit_50_s': 2.0}
NOISE = 1e-2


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


def bench_online_filter(p, traj, repeat):
    """OnlineFilter.step per message (the estimator's path): median, min and 99th
    percentile over episodes of the mean step time of each episode."""
    s, a = traj
    T = a.shape[0]
    f = OnlineFilter(p)
    ts = []
    for _ in range(repeat):
        f.reset()
        t0 = time.perf_counter()
        for k in range(T):
            f.step(s[k], a[k])
        ts.append((time.perf_counter() - t0) / T)
    return med(ts) * 1e6, min(ts) * 1e6, float(np.percentile(ts, 99)) * 1e6


def with_norm_feature(p):
    """``p`` with one more transition feature, the distance |s[0:3] - s[3:6]| (weights 0.5):
    the online step's cost of a nonlinear feature."""
    from star_ros.model import FeatureSpec, StarParams
    names = [f's{i}' for i in range(p.n_state)]
    spec = FeatureSpec.from_terms(names + [{'norm': [names[:3], names[3:6]]}, 'bias'], names)
    K, n = p.n_phases, p.n_state
    W = np.concatenate([p.W[:, :, :n], np.full((K, K, 1), 0.5), p.W[:, :, n:]], axis=2)
    W0 = np.concatenate([p.W0[:, :n], np.full((K, 1), 0.5), p.W0[:, n:]], axis=1)
    return StarParams.create(kind='star', A=p.A, B=p.B, c=p.c, Sigma=p.Sigma, W=W, W0=W0,
                             features=spec)


def bench_single_sequence(p, traj, repeat):
    """One 200-step sequence: smoother / filter / Viterbi of the model (terms included), the
    recursions alone on arrays, and hmmlearn's compiled recursions on the same arrays (a
    stationary matrix: hmmlearn has no state-dependent transitions)."""
    model = StarModel.from_params(p)
    out = {'smoother': timeit(lambda: model.predict_proba(traj), repeat) * 1e3,
           'filter': timeit(lambda: model.filter(traj), repeat) * 1e3,
           'viterbi': timeit(lambda: model.predict(traj), repeat) * 1e3}
    one = pack(as_trajectories([traj]))
    log_pi, trans, log_E = terms_for(p, one)
    P = trans.mean(0)
    P /= P.sum(1, keepdims=True)
    pi = np.exp(log_pi[0])
    logP = np.log(P)
    fns = {'rec_smoother': lambda: hmm.hmm_smoother(one, log_pi, P, log_E),
           'rec_filter': lambda: hmm.hmm_filter(one, log_pi, P, log_E),
           'rec_viterbi': lambda: hmm.hmm_viterbi(one, log_pi, logP, log_E)}
    try:
        from hmmlearn import _hmmc
    except ImportError:
        _hmmc = None
    if _hmmc is not None:
        frame = np.exp(log_E - log_E.max(1, keepdims=True))

        def hl_smoother(frame):
            ll, fwd, sc = _hmmc.forward_scaling(pi, P, frame)
            bwd = _hmmc.backward_scaling(pi, P, frame, sc)
            _hmmc.compute_scaling_xi_sum(fwd, P, bwd, frame)
            g = fwd * bwd
            return g / g.sum(1, keepdims=True)
        # given the likelihoods exp(log_E) precomputed (the recursions alone) ...
        fns['hmmlearn_smoother'] = lambda: hl_smoother(frame)
        fns['hmmlearn_filter'] = lambda: _hmmc.forward_scaling(pi, P, frame)
        fns['hmmlearn_viterbi'] = lambda: _hmmc.viterbi(np.log(pi), logP, log_E)
        # ... and from the same log_E as ours, with the exp(log_E) that hmmlearn's own
        # _compute_likelihood does before its scaled recursions
        fns['hmmlearn_log_smoother'] = lambda: hl_smoother(np.exp(log_E))
        fns['hmmlearn_log_filter'] = lambda: _hmmc.forward_scaling(pi, P, np.exp(log_E))
        # ... and with the row-max shift ours does (what keeps very negative log_E finite)
        fns['hmmlearn_shift_filter'] = lambda: _hmmc.forward_scaling(
            pi, P, np.exp(log_E - log_E.max(1, keepdims=True)))
    # microseconds each: rounds of 100 back-to-back calls, every function once per round
    # (interleaved, so a change of machine load hits all alike); median over the rounds
    rounds = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            rounds[k].append(timeit(fn, 1, number=100))
    out.update({k: med(v) * 1e3 for k, v in rounds.items()})
    return out


def em_floor(prob, params):
    """Seconds of the EM iteration's arithmetic as a few large numpy operations (no per-step
    or per-phase Python): the emission product, the transition softmax, the E-step's
    products over (N, K, K), the dynamics moments and, per source phase, the softmax
    regression's passes of one guarded Newton step (NEWTON_STEPS + 1 value passes and
    NEWTON_STEPS Hessians) over the rows it keeps (all here: the posteriors leave only 2-5 %
    of the rows below the pruning threshold).  A floor for this implementation's operation
    count on this machine."""
    b = prob.batch
    N, K = b.n_samples, prob.K
    n = b.states.shape[1]
    J = prob.emission_regressors
    G = np.ones((K * n, J.shape[1]))
    phi = prob.std_phi(params)
    W = params.W.reshape(K * K, -1)
    xi = np.full((N, K, K), 1.0 / (K * K))
    XY = prob.dd.XY
    phi2 = prob.std_phi2(params)
    rows = phi2.shape[0]
    steps = prob.trans.maxiter
    C = np.ones((rows, K))
    C6 = np.ones((rows, K * (K + 1) // 2))

    def work():
        Z = J @ G.T                                                    # emissions
        Z *= Z
        Z @ np.ones((Z.shape[1], K))
        E = np.exp(phi @ W.T)                                          # transition softmax
        E /= E.sum(1, keepdims=True)
        for _ in range(4):                                             # alpha, beta, xi, gamma
            np.multiply(xi, E.reshape(N, K, K), out=xi)
        for _ in range(K):                                             # dynamics moments
            (XY * xi[:, 0, :1]).T @ XY
        for _ in range(K):                                             # softmax regressions
            for _ in range(steps + 1):                                 # value + gradient
                np.exp(phi[:rows] @ W[:K].T)
                C.T @ phi[:rows]
            for _ in range(steps):                                     # Hessian
                phi2.T @ C6
    return timeit(work, 5)


def bench_init_linear(p, repeat):
    """Initialization of one 20,000-step sequence against the same amount of data as 100
    sequences of 200 steps (CPU seconds)."""
    long_tr, _ = synthetic.sample_dataset(p, 1, 20000, rng=7)
    pieces, _ = synthetic.sample_dataset(p, 100, 200, rng=7)
    out = {}
    for name, data in (('long', long_tr), ('pieces', pieces)):
        ts = []
        for r in range(repeat):
            c0 = time.process_time()
            StarModel(3, random_state=r).initial_parameters(data)
            ts.append(time.process_time() - c0)
        out[name] = med(ts)
    return out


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


class SolvedMStepModel(StarModel):
    """Baseline: the softmax regressions solved to convergence in every M-step (Newton up
    to 50 steps) instead of the default one guarded Newton step (a generalized EM step)."""

    def components(self):
        dyn, init, trans = super().components()
        trans.maxiter = 50
        return dyn, init, trans


def bench_fit(trajs, repeat_fit, model_class=StarModel, **kw):
    """In-process fit; per-iteration times from the callback (one E-step + one M-step)."""
    fit_ts, fit_cpu, iter_ts, n_iters = [], [], [], []
    model = None
    for r in range(repeat_fit):
        stamps = []
        t0, c0 = time.perf_counter(), time.process_time()
        model = model_class(3, random_state=r, **kw).fit(
            trajs, callback=lambda it, ll: stamps.append(time.perf_counter()))
        fit_ts.append(time.perf_counter() - t0)
        fit_cpu.append(time.process_time() - c0)
        if len(stamps) > 1:
            iter_ts.extend(np.diff(stamps))
        n_iters.append(model.monitor_.n_iter)
    return (model, med(fit_ts), med(fit_cpu), (med(iter_ts) if iter_ts else float('nan')),
            n_iters)


def bench_em_iteration(trajs, model, repeat):
    """EM iterations (E-step + M-step) from the fit's initialization: real EM work, the
    iterations of a fit.  Returns medians (wall, E-step wall, CPU), the min, and the floor."""
    batch = pack(as_trajectories(trajs))
    prob = model.em_problem(batch)
    start = model.initial_params_
    ts, te, tc = [], [], []
    with blas_threads():
        params = start
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            post, _ = prob.e_step(params)
            t1 = time.perf_counter()
            params = prob.m_step(params, post)
            ts.append(time.perf_counter() - t0)
            tc.append(time.process_time() - c0)
            te.append(t1 - t0)
        floor = em_floor(prob, params)
    return med(ts), med(te), med(tc), min(ts), floor


def fit_in_fresh_interpreter(trajs, repeat):
    """Wall time of `python -c 'import star_ros.model; load data; fit'` (start-up included),
    with numba's on-disk cache warm (medians of ``repeat``) and once cold (an empty
    NUMBA_CACHE_DIR: every kernel compiled, what the first run on a machine pays)."""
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
            'm.online_filter().step(trajs[0][0][0], trajs[0][1][0])\n'   # the online kernel too
            'print(t1 - t0, t3 - t2, m.monitor_.n_iter)\n')
        env = dict(os.environ, PYTHONPATH=str(ROOT))

        def once(extra_env):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                                 env=dict(env, **extra_env), check=True).stdout.split()
            return time.perf_counter() - t0, float(out[0]), float(out[1])
        walls, imports, fits = zip(*[once({}) for _ in range(repeat)])
        with tempfile.TemporaryDirectory() as cache:
            cold = once({'NUMBA_CACHE_DIR': cache})
        return med(walls), med(imports), med(fits), cold[0]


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
    p = synthetic.make_params(n=6, m=2, K=3, dynamics='full', noise=NOISE, rng=0)
    train500, lab500 = synthetic.sample_dataset(p, 500, 200, rng=1)
    train50 = train500[:50]
    test, _ = synthetic.sample_dataset(p, 50, 200, rng=2)
    print(f'data: n=6, m=2, K=3, phi=[s, 1], full STAR, 200-step sequences, noise {NOISE}')

    us, us_cov, us_naive, us_min = bench_filter_step(p, train500[0], 10 * R)
    of, of_min, of_p99 = bench_online_filter(p, train500[0], 40 * R)
    print(f'\n[online filter]  per message (200-step episode; {40 * R} episodes, load {os.getloadavg()[0]:.2f})')
    print(f'  OnlineFilter.step               {of:8.1f} us   (min {of_min:.1f}, p99 {of_p99:.1f}; target <= {TARGETS["filter_step_us"]:.0f} us)')
    ofn, ofn_min, _ = bench_online_filter(with_norm_feature(p), train500[0], 40 * R)
    print(f'  OnlineFilter.step, + a distance {ofn:8.1f} us   (min {ofn_min:.1f}; phi = [s, |s[:3] - s[3:]|, 1])')
    print(f'  filter_step (function wrapper)  {us:8.1f} us   (min {us_min:.1f})')
    print(f'  filter_step + predicted_cov     {us_cov:8.1f} us   (covariance is computed on access)')
    print(f'  naive reference                 {us_naive:8.1f} us   (x{us_naive / of:.0f})')

    with blas_threads():
        one = bench_single_sequence(p, train500[0], 5 * R)
    print('\n[single sequence]  one 200-step sequence, ms (recursions: median of interleaved rounds of 100 calls)')
    print('  model method (terms incl.)   smoother {smoother:6.3f}  filter {filter:6.3f}  viterbi {viterbi:6.3f}'.format(**one))
    print('  recursions on arrays         smoother {rec_smoother:7.4f}  filter {rec_filter:7.4f}  viterbi {rec_viterbi:7.4f}'.format(**one))
    if 'hmmlearn_smoother' in one:
        print('  hmmlearn (compiled), same    smoother {hmmlearn_smoother:7.4f}  filter {hmmlearn_filter:7.4f}  viterbi {hmmlearn_viterbi:7.4f}'.format(**one))
        print('  ratio recursions / hmmlearn  smoother {:6.1f}  filter {:6.1f}  viterbi {:6.1f}'.format(
            one['rec_smoother'] / one['hmmlearn_smoother'], one['rec_filter'] / one['hmmlearn_filter'],
            one['rec_viterbi'] / one['hmmlearn_viterbi']))
        print('  hmmlearn from log_E (its exp) smoother {hmmlearn_log_smoother:7.4f}  filter {hmmlearn_log_filter:7.4f}'.format(**one)
              + '   ratio ours / it: smoother {:4.1f}  filter {:4.1f}'.format(
                  one['rec_smoother'] / one['hmmlearn_log_smoother'],
                  one['rec_filter'] / one['hmmlearn_log_filter']))
        print('  hmmlearn from log_E, shifted by the row max as ours: filter {hmmlearn_shift_filter:7.4f}'.format(**one)
              + '   ratio ours / it: filter {:4.1f}'.format(one['rec_filter'] / one['hmmlearn_shift_filter']))
        print('  (ours start from log_E: the row-max shift and exp are inside the recursions; '
              'hmmlearn\'s own exp(log_E) is unshifted and raises on underflow)')
    else:
        print('  (hmmlearn not installed: no compiled baseline)')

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
        it, estep, it_cpu, it_min, floor = bench_em_iteration(tr, model, 8)
        gap = (true_model.score(test) - model.score(test)) / n_test
        print(f'  {name:>3} sequences: fit {fit_s:7.3f} s wall, {fit_c:7.3f} s CPU '
              f'({np.median(n_it):.0f} iterations after the k-means/segment-and-regress init)')
        print(f'       EM iteration (first 8 from the init): {it * 1e3:7.1f} ms wall (min {it_min * 1e3:6.1f}), '
              f'{it_cpu * 1e3:7.1f} ms CPU; E-step {estep * 1e3:6.1f} ms; floor {floor * 1e3:6.1f} ms '
              f'(x{it_min / floor:.1f} of the floor)')
        print(f'       held-out log-lik per transition: fit {model.score(test) / n_test:9.4f}, '
              f'true {true_model.score(test) / n_test:9.4f}  (gap {gap:+.4f} nats)')
        if name == '500':
            print(f'       (target: EM iteration on 500 sequences <= {TARGETS["em_iter_500_s"]} s)')
            bm, b_fit, b_cpu, b_it, b_n = bench_fit(tr, rep, model_class=SolvedMStepModel)
            print(f'       baseline, regressions solved to convergence in each M-step: fit {b_fit:7.3f} s '
                  f'wall, {b_cpu:7.3f} s CPU ({np.median(b_n):.0f} iterations, {b_it * 1e3:6.1f} ms each vs {it_s * 1e3:.1f}; '
                  f'x{b_fit / fit_s:.2f} the default fit; objective {bm.monitor_.objective_history[-1]:.3f} '
                  f'vs {model.monitor_.objective_history[-1]:.3f})')
            nv = Naive(p)
            t0 = time.perf_counter()
            for t in tr[:20]:
                nv.forward_backward(*t)
            naive_estep = (time.perf_counter() - t0) / 20 * len(tr)
            print(f'       naive per-sequence E-step, 500 sequences: {naive_estep:6.2f} s '
                  f'(extrapolated from 20; x{naive_estep / estep:.0f} vs batched E-step)')

    lin = bench_init_linear(p, max(1, R // 3))
    print(f'\n[initialization]  one 20,000-step sequence {lin["long"]:6.2f} s CPU, the same amount '
          f'as 100 x 200 steps {lin["pieces"]:6.2f} s CPU (x{lin["long"] / lin["pieces"]:.2f}; target <= 2)')

    wall, imp, fit, cold = fit_in_fresh_interpreter(train50, R)
    print(f'\n[start-up]  fresh interpreter, 50 sequences: wall {wall:6.3f} s '
          f'(import {imp:5.3f} s, fit {fit:5.3f} s)   (target <= {TARGETS["fit_50_s"]} s)')
    print(f'            the same with an empty numba cache (every kernel compiled): wall {cold:6.3f} s '
          f'(compile ~{cold - wall:5.1f} s, once per machine)')

    mb = peak_memory(train500)
    print(f'\n[memory]  peak traced allocation during the 500-sequence fit: {mb:7.1f} MiB')


if __name__ == '__main__':
    main()
