"""The compiled recursions' numerics: the vectorized exp, and the scaled forward pass where
the carried vector gets tiny (rescaling by 2^64) or the log-likelihoods are very negative,
against the log-space reference and path enumeration."""
import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from star_ros.model import hmm, kernels
from star_ros.model.data import as_trajectories, pack


def test_exp_nonpositive_within_one_ulp_of_numpy():
    x = np.concatenate([np.linspace(-708.0, 0.0, 400001), -np.logspace(-300, 2.8, 20001),
                        [0.0, -0.0, -5e-324, -1e-300]])
    x = x[x >= -708.0]
    y = x.copy()
    kernels.exp_nonpositive(y)
    ref = np.exp(x)
    assert np.all(np.abs(y - ref) <= np.spacing(ref))          # at most 1 ulp
    assert y[x == 0.0].tolist() == [1.0] * int((x == 0.0).sum())


def test_exp_nonpositive_flushes_below_the_floor_and_keeps_nan():
    y = np.array([-708.5, -745.0, -1e5, -np.inf, np.nan, -1.0])
    kernels.exp_nonpositive(y)
    assert y[:4].tolist() == [0.0] * 4
    assert np.isnan(y[4]) and y[5] == np.exp(-1.0)


def _terms(rng, T, K, spread):
    """log_pi, a stationary P and log_E with the given per-step spread of log-likelihoods."""
    P = rng.dirichlet(np.ones(K), size=K)
    log_pi = np.log(rng.dirichlet(np.ones(K)))
    log_E = rng.normal(0.0, spread, (T, K)) - 1e4             # very negative everywhere
    return log_pi, P, log_E


def _enumerate(log_pi, logP, log_E):
    T, K = log_E.shape
    paths = np.array(list(itertools.product(range(K), repeat=T)))
    lp = log_pi[paths[:, 0]] + log_E[np.arange(T), paths].sum(1)
    for t in range(1, T):
        lp += logP[paths[:, t - 1], paths[:, t]]
    ll = logsumexp(lp)
    alpha_T = np.zeros(K)
    np.add.at(alpha_T, paths[:, -1], np.exp(lp - ll))
    return ll, alpha_T


@pytest.mark.parametrize('K', [2, 3])
def test_scaled_forward_with_tiny_normalizers_matches_enumeration(K):
    """A near-forbidden transition makes the steps' normalizers ~1e-25 (the carried vector
    drops below 2^-64 every few steps); still exact against all K^T paths."""
    rng = np.random.default_rng(K)
    T = 9
    P = np.full((K, K), 1e-25)
    P[np.arange(K), (np.arange(K) + 1) % K] = 1.0           # the likely move ...
    P /= P.sum(1, keepdims=True)
    log_pi = np.log(np.full(K, 1.0 / K))
    log_E = np.full((T, K), -1e4) + rng.normal(0, 0.1, (T, K))
    log_E[np.arange(T), 0] += 60.0                           # ... while the data says "stay in 0"
    batch = pack(as_trajectories([(np.zeros((T + 1, 1)), np.zeros((T, 1)))]))
    alpha, norm, ll, ok = kernels.recursions(K).forward_scaled(
        batch.batch_sizes, batch.offsets, 1, log_pi[None], log_E, P[None], True)
    assert ok
    # the regime this test is about: normalizers of ~1e-25, carried sums far below 2^-64
    assert (norm[0][1:] < 1e-20).sum() >= (T - 1) // 2 and np.prod(norm[0]) < 2.0 ** -128
    ll_ref, alpha_T = _enumerate(log_pi, np.log(P), log_E)
    assert abs(ll[0] - ll_ref) < 1e-9 * abs(ll_ref)
    np.testing.assert_allclose(alpha[-1], alpha_T, atol=1e-9)
    fwd = hmm.forward(batch, log_pi[None], P, log_E)
    ref = hmm.forward_log(batch, log_pi[None], np.log(P), log_E)
    np.testing.assert_allclose(fwd.log_norm, ref.log_norm, rtol=1e-12)


def test_scaled_recursions_on_long_ragged_batches_match_log_space():
    """Sequences of 3000, 1200 and 7 steps with log-likelihoods around -1e4 and a spread that
    makes the carried sums fall below 2^-64 again and again: filter, smoother and the
    log-likelihoods equal the log-space reference."""
    rng = np.random.default_rng(0)
    K = 3
    lengths = [3000, 7, 1200]
    batch = pack(as_trajectories([(np.zeros((T + 1, 1)), np.zeros((T, 1))) for T in lengths]))
    N, S = batch.n_samples, batch.n_seq
    _, _, log_E = _terms(rng, N, K, spread=8.0)
    log_pi = np.log(rng.dirichlet(np.ones(K), size=S))
    trans = rng.dirichlet(np.ones(K), size=(N - S, K))
    fwd = hmm.forward(batch, log_pi, trans, log_E)
    ref = hmm.forward_log(batch, log_pi, np.log(trans), log_E)
    assert np.all(ref.log_likelihood < -5e4)
    # the scaled path, and the longest sequence's carried sum fell below 2^-64 ten times or more
    _, norm, _, ok = kernels.recursions(K).forward_scaled(
        batch.batch_sizes, batch.offsets, S, log_pi, log_E, trans, False)
    assert ok and np.log(norm[0][batch.offsets[:-1]]).sum() < -10 * 64 * np.log(2.0)
    np.testing.assert_allclose(fwd.alpha, ref.alpha, atol=1e-12)
    np.testing.assert_allclose(fwd.log_likelihood, ref.log_likelihood, rtol=1e-13)
    post = hmm.posterior(batch, log_pi, trans, log_E)
    np.testing.assert_allclose(post.log_likelihood, ref.log_likelihood, rtol=1e-13)
    np.testing.assert_allclose(post.gamma.sum(1), 1.0, atol=1e-12)
    np.testing.assert_allclose(post.xi.sum((1, 2)), 1.0, atol=1e-12)
    # the smoother's last step of each sequence is its filter
    last = batch.offsets[np.array(lengths)[batch.order] - 1] + np.arange(S)
    np.testing.assert_allclose(post.gamma[last], fwd.alpha[last], atol=1e-12)


def test_recursions_refuse_arrays_of_another_number_of_phases():
    """K is compiled into the recursions: arrays with another K are refused, not misread."""
    batch = pack(as_trajectories([(np.zeros((5, 1)), np.zeros((4, 1)))]))
    rec = kernels.recursions(3)
    args = (batch.batch_sizes, batch.offsets, 1)
    with pytest.raises(ValueError, match='K phases'):
        rec.forward_scaled(*args, np.zeros((1, 2)), np.zeros((4, 2)), np.full((1, 2, 2), 0.5), True)
    with pytest.raises(ValueError, match='K phases'):
        rec.viterbi_packed(*args, np.zeros((1, 3)), np.zeros((4, 3)), np.zeros((1, 2, 2)), True)
    assert kernels.recursions(3) is rec and kernels.recursions(2) is not rec


def test_compiled_recursions_are_found_in_the_disk_cache_by_a_new_process(tmp_path):
    """The per-K entry points are closures; a second interpreter must load them from numba's
    cache instead of compiling again (seconds per K at every start otherwise)."""
    import os
    import subprocess
    import sys
    code = ('import numpy as np\n'
            'from star_ros.model import kernels\n'
            'f = kernels.recursions(2).forward_scaled\n'
            'f(np.array([1, 1]), np.array([0, 1, 2]), 1, np.log(np.full((1, 2), 0.5)),\n'
            '  np.zeros((2, 2)), np.full((1, 2, 2), 0.5), True)\n'
            'print(sum(f.stats.cache_hits.values()))\n')
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    hits = [int(subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                               text=True, check=True).stdout) for _ in range(2)]
    assert hits == [0, 1]
