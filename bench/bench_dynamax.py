"""star_ros.model against dynamax in one process (prints figures, asserts nothing).

The data of the EM benchmark rows (bench_model.py): n=6 states, m=2 actions, K=3 phases, full dynamics, 500
sequences of 200 steps (star_ros.model.synthetic, noise 1e-2, as in bench_model.py).

What is compared, and how fairly:
- dynamax has no HMM whose transitions depend on the continuous state (STAR's softmax
  regressions per source phase).  Its closest model class is ``LinearRegressionHMM`` with
  inputs u_t = [s_t, a_t] and emissions y_t = s_{t+1}: exactly star_ros's ARHMM (stationary
  transitions, full dynamics s' = A s + B a + c + noise).  The like-for-like row is star_ros
  ARHMM vs dynamax, both from the same initial parameters (ours, converted); the STAR row is
  star_ros doing *more* work per iteration (K softmax regressions in the M-step, where
  dynamax's transition M-step is a closed-form count) against the same dynamax figure.
- float64 on both sides (``jax_enable_x64``).  star_ros runs its EM on every core
  (``n_threads`` default; BLAS single-threaded inside); XLA uses every core it finds (2
  here): the CPU seconds are printed beside the wall time (bench_parallel.py has the
  iteration at 1 and 2 threads).
- dynamax's EM step is ``fit_em``'s own ``em_step`` (vmapped ``e_step``, ``log_prior``,
  ``m_step``) under ``jax.jit``: the first call (trace + XLA compile) is reported apart from
  the steady-state iterations, which are timed with ``block_until_ready``.
- Single-sequence recursions: dynamax's ``hmm_filter`` / ``hmm_smoother`` /
  ``hmm_posterior_mode`` (jitted inside dynamax) on the same log-likelihoods, initial
  probabilities and transition matrices as star_ros's ``hmm_filter`` / ``hmm_smoother`` /
  ``hmm_viterbi``: a stationary matrix, and STAR's per-step (T-1, K, K) matrices (dynamax
  accepts those too).

dynamax (and jax) are optional: ``pip install dynamax`` (or the ``compare`` extra); without
it this prints why and exits.  Usage: .venv/bin/python bench/bench_dynamax.py [--quick]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

from bench_model import NOISE, med, terms_for, timeit  # noqa: E402
from star_ros.model import StarModel, hmm, synthetic  # noqa: E402
from star_ros.model.data import as_trajectories, pack  # noqa: E402
from star_ros.model.threads import blas_threads  # noqa: E402


def import_dynamax():
    """(jax, jnp, dynamax.hidden_markov_model) or the reason they cannot be imported."""
    try:
        import jax
        jax.config.update('jax_enable_x64', True)
        import jax.numpy as jnp
        from dynamax import hidden_markov_model as dhmm
    except ImportError as exc:
        return None, f'dynamax/jax not importable ({exc}); pip install dynamax'
    return (jax, jnp, dhmm), None


def block_timeit(fn, repeat, number=1):
    """Median seconds of ``fn()`` with the jax result waited for."""
    import jax
    return timeit(lambda: jax.block_until_ready(fn()), repeat, number)


# ============================================================================ single sequence
def single_sequence(p, traj, jx, repeat):
    jax, jnp, dhmm = jx
    one = pack(as_trajectories([traj]))
    log_pi, trans, log_E = terms_for(p, one)
    P = trans.mean(0)
    P /= P.sum(1, keepdims=True)
    pi = np.exp(log_pi[0])
    out = {}
    for label, T in (('stationary', P), ('STAR per-step', trans)):
        logT = np.log(T)
        jpi, jT, jE = jnp.asarray(pi), jnp.asarray(T), jnp.asarray(log_E)
        row = {}
        for name, ours, theirs in (
                ('filter', lambda: hmm.hmm_filter(one, log_pi, T, log_E),
                 lambda: dhmm.hmm_filter(jpi, jT, jE)),
                ('smoother', lambda: hmm.hmm_smoother(one, log_pi, T, log_E),
                 lambda: dhmm.hmm_smoother(jpi, jT, jE)),
                ('viterbi', lambda: hmm.hmm_viterbi(one, log_pi, logT, log_E),
                 lambda: dhmm.hmm_posterior_mode(jpi, jT, jE))):
            t0 = time.perf_counter()
            jax.block_until_ready(theirs())
            compile_s = time.perf_counter() - t0
            row[name] = (timeit(ours, repeat, 100) * 1e3, block_timeit(theirs, repeat, 100) * 1e3,
                         compile_s)
        # the same answers (log-likelihood, smoothed marginals, path)
        ll_ours = hmm.hmm_filter(one, log_pi, T, log_E).log_likelihood[0]
        ll_dx = float(dhmm.hmm_filter(jpi, jT, jE).marginal_loglik)
        g_dx = np.asarray(dhmm.hmm_smoother(jpi, jT, jE).smoothed_probs)
        g_ours = hmm.hmm_smoother(one, log_pi, T, log_E).gamma
        same_path = np.array_equal(np.asarray(dhmm.hmm_posterior_mode(jpi, jT, jE)),
                                   hmm.hmm_viterbi(one, log_pi, logT, log_E).path)
        row['agreement'] = (abs(ll_ours - ll_dx), float(np.abs(g_dx - g_ours).max()), same_path)
        out[label] = row
    return out


# ============================================================================ EM iteration
def em_iteration(trajs, model, repeat):
    """star_ros EM iterations from the fit's initialization (as bench_model.py): medians of
    (wall, CPU, E-step wall) and the min wall, in seconds."""
    prob = model.em_problem(pack(as_trajectories(trajs)))
    params = model.initial_params_
    ts, tc, te = [], [], []
    with blas_threads():
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            post, _ = prob.e_step(params)
            t1 = time.perf_counter()
            params = prob.m_step(params, post)
            ts.append(time.perf_counter() - t0)
            tc.append(time.process_time() - c0)
            te.append(t1 - t0)
    return med(ts), med(tc), med(te), min(ts)


def dynamax_problem(jx, trajs, params):
    """dynamax's LinearRegressionHMM on the trajectories, initialized from star_ros ARHMM
    parameters ``params``: (model, props, carry, emissions, inputs)."""
    jax, jnp, dhmm = jx
    K, n, m = params.n_phases, params.n_state, params.n_action
    emissions = jnp.asarray(np.stack([s[1:] for s, _ in trajs]))            # (B, T, n)
    inputs = jnp.asarray(np.stack([np.hstack([s[:-1], a]) for s, a in trajs]))  # (B, T, n+m)
    model = dhmm.LinearRegressionHMM(K, n + m, n)
    dparams, props = model.initialize(
        initial_probs=jnp.asarray(params.pi), transition_matrix=jnp.asarray(params.P),
        emission_weights=jnp.asarray(np.concatenate([params.A, params.B], axis=2)),
        emission_biases=jnp.asarray(params.c), emission_covariances=jnp.asarray(params.Sigma))
    carry = (dparams, model.initialize_m_step_state(dparams, props))
    return model, props, carry, emissions, inputs


def dynamax_em(jx, trajs, params, repeat):
    """dynamax EM iterations: (compile s, steady median s, steady CPU s, E-step median s,
    E-step compile s, log-probability after the iterations, its log-likelihood of the start
    parameters)."""
    jax, jnp, dhmm = jx
    from functools import partial
    model, props, carry, emissions, inputs = dynamax_problem(jx, trajs, params)

    def em_step(carry):                      # as in dynamax.ssm.SSM.fit_em
        dparams, m_state = carry
        stats, lls = jax.vmap(partial(model.e_step, dparams))(emissions, inputs)
        lp = model.log_prior(dparams) + lls.sum()
        dparams, m_state = model.m_step(dparams, props, stats, m_state)
        return (dparams, m_state), lp

    step = jax.jit(em_step)
    t0 = time.perf_counter()
    state, lp0 = jax.block_until_ready(step(carry))
    compile_s = time.perf_counter() - t0
    ts, tc = [], []
    lp = lp0
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        state, lp = jax.block_until_ready(step(state))
        ts.append(time.perf_counter() - t0)
        tc.append(time.process_time() - c0)
    estep = jax.jit(lambda dp: jax.vmap(partial(model.e_step, dp))(emissions, inputs))
    t0 = time.perf_counter()
    jax.block_until_ready(estep(carry[0]))
    e_compile = time.perf_counter() - t0
    e_s = block_timeit(lambda: estep(carry[0]), repeat)
    ll_start = float(jax.vmap(lambda y, u: model.marginal_log_prob(carry[0], y, u))(
        emissions, inputs).sum())
    return compile_s, med(ts), med(tc), e_s, e_compile, float(lp), ll_start


def dynamax_fit_em(jx, trajs, params, n_iter):
    """Seconds of dynamax's own ``fit_em`` (it traces and compiles its scan on every call)
    with 1 and with ``n_iter`` iterations."""
    jax = jx[0]
    model, props, carry, emissions, inputs = dynamax_problem(jx, trajs, params)
    out = []
    for k in (1, n_iter):
        t0 = time.perf_counter()
        jax.block_until_ready(model.fit_em(carry[0], props, emissions, inputs, num_iters=k,
                                           verbose=False))
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer repeats')
    args = ap.parse_args(argv)
    jx, why = import_dynamax()
    if jx is None:
        print(f'bench_dynamax: skipped: {why}')
        return
    jax = jx[0]
    import dynamax
    R = 3 if args.quick else 7
    print(f'star_ros.model vs dynamax {dynamax.__version__} (jax {jax.__version__}, float64, '
          f'devices {jax.devices()}; numpy {np.__version__}, {os.cpu_count()} CPUs, '
          f'load {os.getloadavg()[0]:.2f}; medians of repeats)')
    p = synthetic.make_params(n=6, m=2, K=3, dynamics='full', noise=NOISE, rng=0)
    trajs, _ = synthetic.sample_dataset(p, 500, 200, rng=1)
    print(f'data: n=6, m=2, K=3, full dynamics, 500 x 200 steps, noise {NOISE}')

    with blas_threads():
        one = single_sequence(p, trajs[0], jx, 2 * R)
    print('\n[single sequence]  one 200-step sequence, ms (medians of rounds of 100 calls): '
          'star_ros / dynamax (ratio); dynamax first call (jit compile) apart')
    for label, row in one.items():
        cells = '   '.join(f'{k} {row[k][0]:.3f} / {row[k][1]:.3f} (x{row[k][1] / row[k][0]:.0f})'
                           for k in ('filter', 'smoother', 'viterbi'))
        comp = ', '.join(f'{row[k][2]:.2f}' for k in ('filter', 'smoother', 'viterbi'))
        dll, dg, same = row['agreement']
        print(f'  {label:14s} {cells}')
        print(f'  {"":14s} compile {comp} s; |log-lik diff| {dll:.1e}, |gamma diff| {dg:.1e}, '
              f'same Viterbi path: {same}')

    print('\n[EM iteration]  500 x 200, E-step + M-step, from the fit\'s initialization')
    rows = {}
    for kind in ('star', 'arhmm'):
        model = StarModel(3, transitions=kind, dynamics='full', random_state=0).fit(trajs)
        it, it_cpu, estep, it_min = em_iteration(trajs, model, 8)
        rows[kind] = (model, it, estep, it_cpu, it_min)
        print(f'  star_ros {kind.upper():5s}  {it * 1e3:7.1f} ms wall (min {it_min * 1e3:6.1f}), '
              f'{it_cpu * 1e3:7.1f} ms CPU; E-step {estep * 1e3:6.1f} ms')
    arhmm = rows['arhmm'][0]
    start = arhmm.initial_params_
    comp, d_it, d_cpu, d_e, d_ecomp, d_lp, d_ll0 = dynamax_em(jx, trajs, start, 8)
    ours_ll0 = float(StarModel.from_params(start).score(trajs))
    print(f'  dynamax LinearRegressionHMM (= ARHMM), from star_ros\'s ARHMM initialization: '
          f'{d_it * 1e3:7.1f} ms wall, {d_cpu * 1e3:7.1f} ms CPU; E-step {d_e * 1e3:6.1f} ms')
    print(f'       jit compile (first call, apart): EM step {comp:5.2f} s, E-step {d_ecomp:5.2f} s')
    print(f'       same start, same model: log-likelihood star_ros {ours_ll0:.6f}, dynamax '
          f'{d_ll0:.6f} (diff {abs(ours_ll0 - d_ll0):.1e})')
    n_fit = 11
    f1, fn = dynamax_fit_em(jx, trajs, start, n_fit)
    print(f'       dynamax fit_em as called (traces and compiles its scan per call): 1 iteration '
          f'{f1:5.2f} s, {n_fit} iterations {fn:5.2f} s')
    for kind, label in (('star', 'STAR (more work: K softmax regressions)'),
                        ('arhmm', 'ARHMM (like for like)')):
        _, it, estep, it_cpu, _ = rows[kind]
        print(f'  ratio dynamax / star_ros {label}: iteration x{d_it / it:.1f} wall, '
              f'x{d_cpu / it_cpu:.1f} CPU; E-step x{d_e / estep:.1f}   (target >= 8)')


if __name__ == '__main__':
    main()
