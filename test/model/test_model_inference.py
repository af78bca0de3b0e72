"""Inference of star_ros.model against brute-force enumeration of all K^N phase paths."""
import itertools

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from star_ros.model import (FeatureSpec, StarModel, StarParams, filter_init, filter_step)
from star_ros.model import inference as inf
from star_ros.model.data import pack, as_trajectories

STATE_NAMES = ['x', 'y', 'z']


def random_params(kind, K, rng, n=3, m=2):
    feats = FeatureSpec.from_terms([{'diff': ['x', 'y']}, 'z', 'bias'], STATE_NAMES)
    d = feats.dim
    A = np.eye(n) + rng.normal(0, 0.2, (K, n, n))
    B = rng.normal(0, 1.0, (K, n, m))
    c = rng.normal(0, 0.3, (K, n))
    Sig = []
    for _ in range(K):
        M = rng.normal(size=(n, n))
        Sig.append(0.3 * M @ M.T + 0.2 * np.eye(n))
    kw = dict(A=A, B=B, c=c, Sigma=np.array(Sig), features=feats,
              feature_mean=np.r_[rng.normal(size=d - 1), 0.0],
              feature_scale=np.r_[rng.uniform(0.5, 2, d - 1), 1.0])
    if kind == 'star':
        return StarParams.create(kind='star', W=rng.normal(0, 1.5, (K, K, d)),
                                 W0=rng.normal(0, 1.5, (K, d)), **kw)
    if kind == 'recurrent':
        return StarParams.create(kind='recurrent', R=rng.normal(0, 1.5, (K, d)),
                                 W0=rng.normal(0, 1.5, (K, d)), **kw)
    P = rng.dirichlet(np.ones(K), size=K)
    return StarParams.create(kind='arhmm', P=P, pi=rng.dirichlet(np.ones(K)), **kw)


def random_traj(T, rng, n=3, m=2):
    return rng.normal(0, 1, (T + 1, n)), rng.normal(0, 1, (T, m))


# ------------------------------------------------------------------ independent model terms
def ref_terms(p: StarParams, states, actions):
    """Emission and transition log-probabilities computed from first principles."""
    T, K = actions.shape[0], p.n_phases
    logE = np.array([[multivariate_normal(p.A[k] @ states[t] + p.B[k] @ actions[t] + p.c[k],
                                          p.Sigma[k]).logpdf(states[t + 1]) for k in range(K)]
                     for t in range(T)])

    def phi(s):
        raw = s @ p.feature_matrix + p.feature_offset
        return (raw - p.feature_mean) / p.feature_scale

    def lsm(z):
        return z - logsumexp(z)

    if p.kind == 'star':
        log_pi = lsm(p.W0 @ phi(states[0]))
        logP = np.array([[lsm(p.W[i] @ phi(states[t])) for i in range(K)] for t in range(T)])
    elif p.kind == 'recurrent':      # destination-only: every source row the same
        log_pi = lsm(p.W0 @ phi(states[0]))
        logP = np.array([[lsm(p.R @ phi(states[t])) for i in range(K)] for t in range(T)])
    else:
        log_pi = np.log(p.pi)
        logP = np.repeat(np.log(p.P)[None], T, 0)
    return logE, log_pi, logP      # logP[t] used for t >= 1


def brute_force(p, states, actions):
    logE, log_pi, logP = ref_terms(p, states, actions)
    T, K = logE.shape
    paths = np.array(list(itertools.product(range(K), repeat=T)))
    lp = log_pi[paths[:, 0]] + logE[np.arange(T), paths].sum(1)
    for t in range(1, T):
        lp += logP[t, paths[:, t - 1], paths[:, t]]
    ll = logsumexp(lp)
    w = np.exp(lp - ll)
    gamma = np.zeros((T, K))
    xi = np.zeros((max(T - 1, 0), K, K))
    for t in range(T):
        np.add.at(gamma[t], paths[:, t], w)
        if t >= 1:
            np.add.at(xi[t - 1], (paths[:, t - 1], paths[:, t]), w)
    # filtered: p(rho_t | s_0..s_{t+1}) from the prefix paths only
    alpha = np.zeros((T, K))
    for t in range(T):
        pre = np.array(list(itertools.product(range(K), repeat=t + 1)))
        lq = log_pi[pre[:, 0]] + logE[np.arange(t + 1), pre].sum(1)
        for u in range(1, t + 1):
            lq += logP[u, pre[:, u - 1], pre[:, u]]
        wq = np.exp(lq - logsumexp(lq))
        np.add.at(alpha[t], pre[:, t], wq)
    best = paths[np.argmax(lp)]
    return dict(ll=ll, gamma=gamma, xi=xi, alpha=alpha, viterbi=best, viterbi_lp=lp.max())


CASES = [('star', 2), ('star', 3), ('arhmm', 2), ('arhmm', 3), ('recurrent', 2),
         ('recurrent', 3)]


@pytest.mark.parametrize('kind,K', CASES)
def test_terms_match_first_principles(kind, K):
    rng = np.random.default_rng(10 + K)
    p = random_params(kind, K, rng)
    s, a = random_traj(6, rng)
    logE, log_pi, logP = ref_terms(p, s, a)
    np.testing.assert_allclose(inf.emission_log_likelihoods(p, s[:-1], a, s[1:]), logE,
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(inf.initial_log_probs(p, s[:1])[0], log_pi, atol=1e-12)
    lt = inf.transition_log_probs(p, s[1:-1])
    lt = np.broadcast_to(lt, (5, K, K)) if lt.ndim == 2 else lt
    np.testing.assert_allclose(lt, logP[1:], atol=1e-12)


@pytest.mark.parametrize('kind,K', CASES)
def test_forward_backward_vs_brute_force(kind, K):
    """One packed batch of sequences of different lengths vs per-sequence enumeration."""
    rng = np.random.default_rng(100 * K + (kind == 'star'))
    p = random_params(kind, K, rng)
    lengths = [5, 7, 1, 3, 6, 7, 2]
    trajs = [random_traj(T, rng) for T in lengths]
    model = StarModel.from_params(p, state_names=STATE_NAMES)
    batch, post = model.posterior(trajs)
    lls = model.log_likelihoods(trajs)
    gammas = batch.unpack(post.gamma)
    alphas = model.filter(trajs)
    smooth = model.predict_proba(trajs)
    paths = model.predict(trajs)
    # xi rows are rows S..N-1 of the packed layout
    S = batch.n_seq
    for i, (s, a) in enumerate(trajs):
        bf = brute_force(p, s, a)
        assert abs(lls[i] - bf['ll']) < 1e-9, (i, lls[i], bf['ll'])
        np.testing.assert_allclose(gammas[i], bf['gamma'], atol=1e-9)
        np.testing.assert_allclose(smooth[i], bf['gamma'], atol=1e-9)
        np.testing.assert_allclose(alphas[i], bf['alpha'], atol=1e-9)
        rows = batch.rows_of(i)[1:]
        np.testing.assert_allclose(post.xi[rows - S], bf['xi'], atol=1e-9)
        np.testing.assert_array_equal(paths[i], bf['viterbi'])
    assert abs(model.score(trajs) - sum(brute_force(p, s, a)['ll'] for s, a in trajs)) < 1e-8


@pytest.mark.parametrize('kind,K', CASES)
def test_viterbi_log_prob_and_log_space_reference(kind, K):
    rng = np.random.default_rng(7 + K)
    p = random_params(kind, K, rng)
    trajs = [random_traj(T, rng) for T in (7, 4, 6)]
    batch = pack(as_trajectories(trajs))
    S = batch.n_seq
    logE = inf.emission_log_likelihoods(p, batch.states, batch.actions, batch.next_states)
    log_pi = inf.initial_log_probs(p, batch.states[:S])
    lt = inf.transition_log_probs(p, batch.states[S:])
    path, best = inf.viterbi(batch, log_pi, lt, logE)
    fast = inf.forward(batch, log_pi, inf.transition_probs(p, batch.states[S:]), logE)
    ref = inf.forward_log(batch, log_pi, lt, logE)
    np.testing.assert_allclose(fast.alpha, ref.alpha, atol=1e-12)
    np.testing.assert_allclose(fast.log_likelihood, ref.log_likelihood, atol=1e-9)
    for i, (s, a) in enumerate(trajs):
        bf = brute_force(p, s, a)
        assert abs(best[batch.rank[i]] - bf['viterbi_lp']) < 1e-9


@pytest.mark.parametrize('kind,K', CASES)
def test_filter_step_loop_equals_offline_filter(kind, K):
    rng = np.random.default_rng(3 + K)
    p = random_params(kind, K, rng)
    s, a = random_traj(7, rng)
    model = StarModel.from_params(p, state_names=STATE_NAMES)
    F = model.filter((s, a))
    bf = brute_force(p, s, a)
    logE, log_pi, logP = ref_terms(p, s, a)
    fs = filter_init(p)
    total = 0.0
    a_ext = np.vstack([a, np.zeros((1, a.shape[1]))])      # the hold command after the last state
    for k in range(len(s)):
        res = filter_step(p, fs, s[k], a_ext[k])
        fs = res.state
        total += res.log_likelihood
        if k == 0:
            assert res.phase_posterior is None and res.log_likelihood == 0.0
            assert res.switch_probability == 0.0
            np.testing.assert_allclose(res.phase_prior, np.exp(log_pi), atol=1e-12)
        else:
            np.testing.assert_allclose(res.phase_posterior, F[k - 1], atol=1e-12)
            np.testing.assert_allclose(res.phase_posterior, bf['alpha'][k - 1], atol=1e-9)
            if k < len(a):
                Pk = np.exp(logP[k])
                np.testing.assert_allclose(res.phase_prior, res.phase_posterior @ Pk, atol=1e-12)
                sw = 1 - np.sum(res.phase_posterior * np.diag(Pk))
                assert abs(res.switch_probability - sw) < 1e-12
        # predicted next state: phase mixture of the K Gaussians
        w = res.phase_prior
        mus = np.array([p.A[j] @ s[k] + p.B[j] @ a_ext[k] + p.c[j] for j in range(K)])
        mean = w @ mus
        cov = sum(w[j] * (p.Sigma[j] + np.outer(mus[j] - mean, mus[j] - mean)) for j in range(K))
        np.testing.assert_allclose(res.predicted_mean, mean, atol=1e-12)
        np.testing.assert_allclose(res.predicted_cov, cov, atol=1e-12)
    assert abs(total - bf['ll']) < 1e-9


def test_filter_step_rejects_bad_input_without_advancing():
    rng = np.random.default_rng(0)
    p = random_params('star', 3, rng)
    fs = filter_init(p)
    fs = filter_step(p, fs, np.zeros(3), np.zeros(2)).state
    with pytest.raises(ValueError, match='non-finite'):
        filter_step(p, fs, np.array([0.0, np.nan, 0.0]), np.zeros(2))
    with pytest.raises(ValueError, match='non-finite'):
        filter_step(p, fs, np.zeros(3), np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match='shape'):
        filter_step(p, fs, np.zeros(4), np.zeros(2))
    assert fs.step == 1
    res = filter_step(p, fs, np.ones(3), np.zeros(2))
    assert res.state.step == 2 and np.isfinite(res.log_likelihood)


def test_log_space_fallback_when_probabilities_underflow():
    """Forbidden transitions (P == 0 in float) and emissions 1e5 nats apart still work."""
    K = 2
    feats = FeatureSpec.from_terms(['x', 'bias'], ['x'])
    # phase 1 reachable only when x > 0 (logit 2000 * x)
    W = np.zeros((K, K, 2))
    W[0, 1, 0] = 2000.0
    W[1, 1, 0] = 2000.0
    p = StarParams.create(kind='star', A=np.ones((K, 1, 1)), B=np.zeros((K, 1, 1)),
                          c=np.array([[0.0], [5.0]]), Sigma=np.full((K, 1, 1), 1e-2), W=W,
                          W0=np.array([[1.0, 0.0], [0.0, 0.0]]), features=feats)
    s = np.array([[-1.0], [-1.0], [4.0], [9.0]])        # the jump of 5 needs phase 1 at t=1 ...
    a = np.zeros((3, 1))                                 # ... but x_1 = -1 forbids it
    model = StarModel.from_params(p)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter('error')              # the fallback prints no numpy warnings
        ll = model.score([(s, a)])
        g = model.predict_proba((s, a))
        model.predict((s, a))
        f = model.online_filter()
        for k in range(len(a)):
            f.step(s[k], a[k])
    assert np.isfinite(ll) and np.all(np.isfinite(g))
    np.testing.assert_allclose(g.sum(1), 1.0)
    bf = brute_force(p, s, a)
    assert abs(ll - bf['ll']) < 1e-6 * abs(bf['ll'])
    np.testing.assert_allclose(g, bf['gamma'], atol=1e-9)


def test_long_sequences_are_numerically_safe():
    rng = np.random.default_rng(5)
    p = random_params('star', 3, rng)
    p = p.replace(A=np.repeat(0.7 * np.eye(3)[None], 3, 0))     # stable dynamics
    model = StarModel.from_params(p, state_names=STATE_NAMES)
    a = rng.normal(0, 1, (5000, 2))
    states, _ = model.sample(np.zeros(3), a, 1, rng)
    traj = (states[0], a)
    g = model.predict_proba(traj)
    ll = model.score([traj])
    assert np.isfinite(ll) and np.all(np.isfinite(g))
    fs = filter_init(p)
    tot = 0.0
    for k in range(5001):
        r = filter_step(p, fs, states[0][k], a[k] if k < 5000 else np.zeros(2))
        fs = r.state
        tot += r.log_likelihood
    assert abs(tot - ll) < 1e-6 * abs(ll)


def test_sample_shapes_and_phase_statistics():
    rng = np.random.default_rng(1)
    p = random_params('arhmm', 2, rng)
    p = p.replace(P=np.array([[1.0, 0.0], [0.0, 1.0]]), pi=np.array([1.0, 0.0]))
    model = StarModel.from_params(p, state_names=STATE_NAMES)
    a = rng.normal(size=(20, 2))
    states, phases = model.sample(np.ones(3), a, 50, rng=3)
    assert states.shape == (50, 21, 3) and phases.shape == (50, 20)
    assert np.all(phases == 0)
    np.testing.assert_allclose(states[:, 0], 1.0)
    # one-step noise statistics match Sigma of phase 0
    r = states[:, 1] - (np.ones(3) @ p.A[0].T + a[0] @ p.B[0].T + p.c[0])
    assert np.all(np.abs(np.cov(r.T) - p.Sigma[0]) < 0.6 * np.sqrt(np.outer(np.diag(p.Sigma[0]),
                                                                              np.diag(p.Sigma[0]))) + 0.2)
    st2, ph2 = model.sample(np.ones(3), a, 50, rng=3)
    np.testing.assert_array_equal(st2, states)


def test_trajectory_validation_names_the_trajectory():
    rng = np.random.default_rng(0)
    p = random_params('star', 2, rng)
    model = StarModel.from_params(p, state_names=STATE_NAMES)
    good = random_traj(4, rng)
    bad_s = random_traj(4, rng)
    bad_s[0][2, 1] = np.nan
    with pytest.raises(ValueError, match=r'trajectory 1: states contain NaN or inf at row\(s\) \[2\]'):
        model.score([good, bad_s])
    bad_a = random_traj(4, rng)
    bad_a[1][3, 0] = np.inf
    with pytest.raises(ValueError, match='trajectory 2: actions contain NaN or inf'):
        model.fit([good, good, bad_a])
    with pytest.raises(ValueError, match='trajectory 0: 5 states but 5 actions'):
        model.score([(good[0], np.zeros((5, 2)))])
    with pytest.raises(ValueError, match='trajectory 0: states have 2 dims, model expects 3'):
        model.score([(np.zeros((3, 2)), np.zeros((2, 2)))])


def test_packing_layout_roundtrip():
    rng = np.random.default_rng(0)
    lengths = [3, 9, 1, 9, 4]
    trajs = [random_traj(T, rng) for T in lengths]
    b = pack(as_trajectories(trajs))
    assert b.n_samples == sum(lengths)
    np.testing.assert_array_equal(b.batch_sizes, [(np.array(lengths) > t).sum() for t in range(9)])
    for i, (s, a) in enumerate(trajs):
        r = b.rows_of(i)
        np.testing.assert_array_equal(b.states[r], s[:-1])
        np.testing.assert_array_equal(b.next_states[r], s[1:])
        np.testing.assert_array_equal(b.actions[r], a)
        # the predecessor of row r[t] is r[t-1]
        np.testing.assert_array_equal(b.prev_index[r[1:] - b.n_seq], r[:-1])


def test_model_package_imports_no_ros_and_stays_light():
    import subprocess
    import sys
    code = ('import sys; import star_ros.model; '
            'bad = [m for m in ("rclpy", "scipy.optimize") if m in sys.modules]; '
            'print(",".join(bad))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == '', out.stdout


def test_blas_thread_limit_is_scoped():
    from star_ros.model import threads
    ctl = threads.blas_controller()
    blas = [i for i in ctl.info() if i['user_api'] == 'blas']
    assert blas, 'no BLAS found'
    before = [i['num_threads'] for i in blas]
    with threads.blas_threads(1):
        inside = [i['num_threads'] for i in ctl.select(user_api='blas').info()]
    after = [i['num_threads'] for i in threads.blas_controller().select(user_api='blas').info()]
    assert after == before
    assert all(x == 1 for x in inside)
