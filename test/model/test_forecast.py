"""StarModel.forecast against brute-force enumeration of phase paths (prefix and horizon)."""
import itertools

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from star_ros.model import FeatureSpec, StarModel, StarParams
from star_ros.model.forecast import OneStepPredictor, forecast_every_step

NAMES = ['x', 'y']


def tiny_params(kind, rng, K=3, n=2, m=1, noise=0.3, dynamics='full'):
    feats = FeatureSpec.from_terms([{'diff': ['x', 'y']}, 'x', 'bias'], NAMES)
    A = (np.eye(n) + rng.normal(0, 0.2, (K, n, n))) if dynamics == 'full' \
        else np.repeat(np.eye(n)[None], K, 0)
    kw = dict(A=A, B=rng.normal(0, 1.0, (K, n, m)), c=rng.normal(0, 0.3, (K, n)),
              Sigma=np.array([noise ** 2 * np.eye(n) for _ in range(K)]), features=feats)
    if kind == 'star':
        return StarParams.create(kind='star', W=rng.normal(0, 1.5, (K, K, feats.dim)),
                                 W0=rng.normal(0, 1.5, (K, feats.dim)), **kw)
    return StarParams.create(kind='arhmm', P=rng.dirichlet(np.ones(K), size=K),
                             pi=rng.dirichlet(np.ones(K)), **kw)


def phi(p, s):
    return ((s @ p.feature_matrix + p.feature_offset) - p.feature_mean) / p.feature_scale


def trans(p, s):
    """(K, K) p(rho' = j | rho = i, s) from first principles."""
    if p.kind == 'arhmm':
        return p.P
    z = np.einsum('ijd,d->ij', p.W, phi(p, s))
    return np.exp(z - logsumexp(z, axis=1, keepdims=True))


def initial(p, s0):
    if p.kind == 'arhmm':
        return p.pi
    z = p.W0 @ phi(p, s0)
    return np.exp(z - logsumexp(z))


def brute_prior(p, states, actions):
    """p(rho_t | s_0..s_t): every path rho_0..rho_{t-1} enumerated, then one more step."""
    K, t = p.n_phases, actions.shape[0]
    if t == 0:
        return initial(p, states[0])
    logE = np.array([[multivariate_normal(p.A[k] @ states[i] + p.B[k] @ actions[i] + p.c[k],
                                          p.Sigma[k]).logpdf(states[i + 1]) for k in range(K)]
                     for i in range(t)])
    out = np.zeros(K)
    for path in itertools.product(range(K), repeat=t):
        lp = np.log(initial(p, states[0])[path[0]]) + logE[0, path[0]]
        for i in range(1, t):
            lp += np.log(trans(p, states[i])[path[i - 1], path[i]]) + logE[i, path[i]]
        out += np.exp(lp) * trans(p, states[t])[path[-1]]
    return out / out.sum()


def brute_horizon(p, s_t, prior, future):
    """Noise-free futures: every phase path over the horizon with its probability; returns
    (mean state (H, n), phase marginals (H, K))."""
    K, H = p.n_phases, future.shape[0]
    mean, marg = np.zeros((H, p.n_state)), np.zeros((H, K))
    for path in itertools.product(range(K), repeat=H):
        w, s, visited = prior[path[0]], s_t, []
        for h in range(H):
            if h:
                w *= trans(p, s)[path[h - 1], path[h]]
            s = p.A[path[h]] @ s + p.B[path[h]] @ future[h] + p.c[path[h]]
            visited.append(s)
        for h in range(H):           # the whole path's probability
            mean[h] += w * visited[h]
            marg[h, path[h]] += w
    return mean, marg


def episode(rng, T, n=2, m=1):
    return rng.normal(0, 1, (T + 1, n)), rng.normal(0, 1, (T, m))


@pytest.mark.parametrize('kind', ['star', 'arhmm'])
@pytest.mark.parametrize('t', [0, 1, 4])
def test_prior_and_first_step_exact(kind, t):
    rng = np.random.default_rng(3 + t)
    p = tiny_params(kind, rng)
    model = StarModel.from_params(p)
    states, actions = episode(rng, t)
    future = rng.normal(0, 1, (3, 1))
    fc = model.forecast(states, actions, future)
    prior = brute_prior(p, states, actions)
    np.testing.assert_allclose(fc.prior, prior, rtol=1e-8, atol=1e-12)
    first = sum(prior[k] * (p.A[k] @ states[-1] + p.B[k] @ future[0] + p.c[k]) for k in range(3))
    np.testing.assert_allclose(fc.mean[0], first, rtol=1e-8, atol=1e-12)
    assert fc.mean.shape == (3, 2) and fc.phase_probs.shape == (3, 3) and fc.samples is None


def test_arhmm_b_only_mean_exact_over_the_horizon():
    """State-independent transitions and A = I: the mixture mean is the exact expectation."""
    rng = np.random.default_rng(11)
    p = tiny_params('arhmm', rng, dynamics='b_only')
    model = StarModel.from_params(p)
    states, actions = episode(rng, 3)
    future = rng.normal(0, 1, (4, 1))
    fc = model.forecast(states, actions, future)
    mean, marg = brute_horizon(p, states[-1], brute_prior(p, states, actions), future)
    np.testing.assert_allclose(fc.mean, mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fc.phase_probs, marg, rtol=1e-8, atol=1e-10)


def test_star_samples_match_path_enumeration():
    """Nearly noise-free STAR: the sampled futures' mean and phase frequencies are those of
    the enumerated phase paths, within Monte-Carlo error."""
    rng = np.random.default_rng(5)
    p = tiny_params('star', rng, noise=1e-6)
    model = StarModel.from_params(p)
    states = np.array([[0.1, -0.2], [0.3, 0.0], [0.2, 0.4]])
    actions = np.array([[0.5], [-0.3]])
    future = np.array([[0.4], [-0.2], [0.1], [0.3]])
    S = 40000
    fc = model.forecast(states, actions, future, n_samples=S, rng=7)
    mean, marg = brute_horizon(p, states[-1], fc.prior, future)
    assert fc.samples.shape == (S, 4, 2) and fc.sample_phases.shape == (S, 4)
    spread = fc.samples.std(0) + 1e-12
    assert np.all(np.abs(fc.samples.mean(0) - mean) < 5 * spread / np.sqrt(S))
    freq = np.stack([np.bincount(fc.sample_phases[:, h], minlength=3) / S for h in range(4)])
    assert np.all(np.abs(freq - marg) < 5 * np.sqrt(marg * (1 - marg) / S) + 1e-9)
    # the mixture rollout is the moment approximation: exact at h = 1 only
    np.testing.assert_allclose(fc.mean[0], mean[0], rtol=1e-9, atol=1e-12)


def test_mixture_is_the_controls_rollout():
    """The control's ModelRollout runs the same one-step prediction."""
    from star_ros.control.rollout import ModelRollout, rollout_naive
    rng = np.random.default_rng(2)
    p = tiny_params('star', rng)
    assert isinstance(ModelRollout(p), OneStepPredictor)
    acts = rng.normal(0, 1, (5, 6, 1))
    b0 = np.array([0.2, 0.5, 0.3])
    got = ModelRollout(p).mixture(np.array([0.1, 0.2]), b0, acts)
    ref = rollout_naive(p, np.array([0.1, 0.2]), b0, acts)
    for g, r in zip(got, ref):
        np.testing.assert_allclose(g, r, rtol=1e-10, atol=1e-12)


def test_forecast_refuses_bad_shapes():
    rng = np.random.default_rng(0)
    model = StarModel.from_params(tiny_params('star', rng))
    states, actions = episode(rng, 2)
    with pytest.raises(ValueError, match='states need 2 actions'):
        model.forecast(states, actions[:1], np.zeros((2, 1)))
    with pytest.raises(ValueError, match='horizon 0'):
        model.forecast(states, actions, np.zeros((0, 1)))
    with pytest.raises(ValueError, match='NaN'):
        model.forecast(states, actions, np.array([[np.nan]]))


@pytest.mark.parametrize('kind', ['star', 'arhmm'])
def test_forecast_every_step_is_forecast_of_each_prefix(kind):
    rng = np.random.default_rng(9)
    model = StarModel.from_params(tiny_params(kind, rng))
    states, actions = episode(rng, 7)
    starts, means = forecast_every_step(model, states, actions, 3)
    assert starts.tolist() == [0, 1, 2, 3, 4]
    for i, t in enumerate(starts):
        fc = model.forecast(states[:t + 1], actions[:t], actions[t:t + 3])
        np.testing.assert_allclose(means[i], fc.mean, rtol=1e-9, atol=1e-12)
    assert forecast_every_step(model, states, actions, 8)[1].shape == (0, 8, 2)
