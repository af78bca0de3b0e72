"""Nonlinear transition features (abs, norm, project): values against direct numpy formulas,
inference against brute-force path enumeration, the online filter against the offline one,
forecasts and the MPC rollout, model files."""
import itertools
import json

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from star_ros.model import (FeatureSpec, ModelFileError, OnlineFilter, StarModel, StarParams,
                            load_model, save_model)
from star_ros.model import featuremap, onlinekernel
from star_ros.model import inference as inf

NAMES = ['gx', 'gy', 'bx', 'by']
TERMS = ['bias',
         {'norm': [['gx', 'gy'], ['bx', 'by']]},                       # gripper-block distance
         {'abs': {'diff': ['gx', 'bx']}},
         {'abs': 'gy'},
         {'project': {'vector': ['gx', 'gy'], 'onto': [['bx', 'by'], ['gx', 'gy']]}},
         {'project': {'vector': [['gx', 'gy'], ['bx', 'by']], 'direction': [1, 2]}},
         {'norm': ['bx', 'by']},
         {'diff': ['gx', 'by']}]
SPEC = FeatureSpec.from_terms(TERMS, NAMES)


def direct_phi(s):
    """(N, 8) the features of TERMS written out by hand."""
    g, b = s[:, :2], s[:, 2:4]
    to_block = b - g
    size = np.sqrt((to_block ** 2).sum(1))
    along = np.where(size > 1e-9, (g * to_block).sum(1) / np.where(size > 0, size, 1), 0.0)
    fixed = ((g - b) @ np.array([1.0, 2.0])) / np.sqrt(5.0)
    return np.column_stack([np.ones(len(s)), np.linalg.norm(g - b, axis=1),
                            np.abs(s[:, 0] - s[:, 2]), np.abs(s[:, 1]), along, fixed,
                            np.linalg.norm(b, axis=1), s[:, 0] - s[:, 3]])


def test_values_match_direct_formulas_and_the_compiled_form():
    rng = np.random.default_rng(0)
    S = rng.normal(size=(200, 4))
    S[:3, 2:4] = S[:3, :2]                 # gripper on the block: no direction to project on
    want = direct_phi(S)
    assert np.all(want[:3, 4] == 0.0)
    np.testing.assert_allclose(SPEC.transform(S), want, rtol=1e-13, atol=1e-13)
    one = np.empty(SPEC.dim)
    for s in S:
        onlinekernel.feature_row(s @ SPEC.matrix + SPEC.offset, SPEC.ops, one)
        np.testing.assert_allclose(one, direct_phi(s[None])[0], rtol=1e-13, atol=1e-13)
    assert onlinekernel.ZERO_DIRECTION == featuremap.ZERO_DIRECTION
    assert SPEC.names[1] == 'norm([gx,gy]-[bx,by])' and SPEC.names[3] == '|gy|'


def test_linear_specs_keep_their_matrix_and_fixed_projection_is_linear():
    lin = FeatureSpec.from_terms([{'diff': ['gx', 'bx']}, 'gy', 'bias'], NAMES)
    assert lin.ops is None and lin.matrix.shape == (4, 3)
    np.testing.assert_array_equal(lin.matrix[:, 0], [1, 0, -1, 0])
    proj = FeatureSpec.from_terms([{'project': {'vector': ['gx', 'gy'], 'direction': [3, 4]}}],
                                  NAMES)
    assert proj.is_linear
    np.testing.assert_allclose(proj.matrix[:, 0], [0.6, 0.8, 0, 0], rtol=1e-15)


def test_only_the_bias_is_constant_and_nonlinear_columns_are_standardized():
    from star_ros.model.em import feature_scaling
    np.testing.assert_array_equal(SPEC.bias_mask, [True] + [False] * 7)
    rng = np.random.default_rng(1)
    phi = SPEC.transform(rng.normal(size=(500, 4)))
    mean, scale = feature_scaling(phi, SPEC.bias_mask)
    assert mean[0] == 0 and scale[0] == 1
    np.testing.assert_allclose(mean[1:], phi[:, 1:].mean(0))
    np.testing.assert_allclose(scale[1:], phi[:, 1:].std(0))


def test_round_trips_through_dict_and_arrays():
    assert FeatureSpec.from_dict(json.loads(json.dumps(SPEC.to_dict()))) == SPEC
    no_fixed = FeatureSpec.from_terms([t for t in TERMS if not (
        isinstance(t, dict) and 'direction' in t.get('project', {}))], NAMES)
    back = FeatureSpec.from_arrays(no_fixed.matrix, no_fixed.offset, NAMES, ops=no_fixed.ops)
    assert back == no_fixed and len(back.terms) == 7
    with pytest.raises(ValueError, match='feature column 5: is not a term'):
        FeatureSpec.from_arrays(SPEC.matrix, SPEC.offset, NAMES, ops=SPEC.ops)


# ------------------------------------------------------------------ inference
def random_params(kind, K, rng, n=4, m=2, spec=SPEC):
    d = spec.dim
    Sig = []
    for _ in range(K):
        M = rng.normal(size=(n, n))
        Sig.append(0.3 * M @ M.T + 0.2 * np.eye(n))
    kw = dict(A=np.eye(n) + rng.normal(0, 0.2, (K, n, n)), B=rng.normal(0, 1.0, (K, n, m)),
              c=rng.normal(0, 0.3, (K, n)), Sigma=np.array(Sig), features=spec,
              feature_mean=np.r_[0.0, rng.normal(size=d - 1)],
              feature_scale=np.r_[1.0, rng.uniform(0.5, 2, d - 1)])
    if kind == 'star':
        return StarParams.create(kind='star', W=rng.normal(0, 1.5, (K, K, d)),
                                 W0=rng.normal(0, 1.5, (K, d)), **kw)
    return StarParams.create(kind='recurrent', R=rng.normal(0, 1.5, (K, d)),
                             W0=rng.normal(0, 1.5, (K, d)), **kw)


def brute_force(p, states, actions):
    """Log-likelihood, smoothed and filtered marginals from all K^T phase paths, with the
    features from :func:`direct_phi`."""
    T, K = actions.shape[0], p.n_phases
    logE = np.array([[multivariate_normal(p.A[k] @ states[t] + p.B[k] @ actions[t] + p.c[k],
                                          p.Sigma[k]).logpdf(states[t + 1]) for k in range(K)]
                     for t in range(T)])
    phi = (direct_phi(states) - p.feature_mean) / p.feature_scale
    W = p.W if p.kind == 'star' else np.repeat(p.R[None], K, 0)
    log_pi = p.W0 @ phi[0] - logsumexp(p.W0 @ phi[0])
    logP = np.einsum('ijd,td->tij', W, phi)
    logP -= logsumexp(logP, axis=2, keepdims=True)

    def path_logp(paths):
        lp = log_pi[paths[:, 0]] + logE[np.arange(paths.shape[1]), paths].sum(1)
        for t in range(1, paths.shape[1]):
            lp += logP[t, paths[:, t - 1], paths[:, t]]
        return lp

    paths = np.array(list(itertools.product(range(K), repeat=T)))
    lp = path_logp(paths)
    w = np.exp(lp - logsumexp(lp))
    gamma = np.stack([np.bincount(paths[:, t], w, K) for t in range(T)])
    alpha = np.zeros((T, K))
    for t in range(T):
        pre = np.array(list(itertools.product(range(K), repeat=t + 1)))
        lq = path_logp(pre)
        alpha[t] = np.bincount(pre[:, t], np.exp(lq - logsumexp(lq)), K)
    return logsumexp(lp), gamma, alpha


@pytest.mark.parametrize('kind,K', [('star', 2), ('star', 3), ('recurrent', 3)])
def test_inference_matches_brute_force(kind, K):
    rng = np.random.default_rng(20 + K)
    p = random_params(kind, K, rng)
    model = StarModel.from_params(p, features=SPEC, state_names=NAMES)
    trajs = [(rng.normal(0, 1, (T + 1, 4)), rng.normal(0, 1, (T, 2))) for T in (6, 3, 1)]
    trajs[0][0][2, 2:4] = trajs[0][0][2, :2]           # a zero projection direction on the way
    lls, smooth, alphas = (model.log_likelihoods(trajs), model.predict_proba(trajs),
                           model.filter(trajs))
    for i, (s, a) in enumerate(trajs):
        ll, gamma, alpha = brute_force(p, s, a)
        assert abs(lls[i] - ll) < 1e-9
        np.testing.assert_allclose(smooth[i], gamma, atol=1e-9)
        np.testing.assert_allclose(alphas[i], alpha, atol=1e-9)


@pytest.mark.parametrize('kind', ['star', 'recurrent'])
def test_online_filter_equals_offline_filter(kind):
    rng = np.random.default_rng(7)
    p = random_params(kind, 3, rng)
    s, a = rng.normal(0, 1, (41, 4)), rng.normal(0, 1, (40, 2))
    s[5, 2:4] = s[5, :2]
    alpha = np.asarray(StarModel.from_params(p, features=SPEC).filter((s, a)))
    f = OnlineFilter(p)
    out = [f.step(s[k], a[k]) for k in range(40)]
    posts = np.array([r.phase_posterior for r in out[1:]])
    np.testing.assert_allclose(posts, alpha[:39], rtol=0, atol=1e-12)
    # the online log-likelihoods, log p(s_k | s_0..s_{k-1}), add up to the offline one
    ll_prefix = StarModel.from_params(p, features=SPEC).log_likelihoods([(s[:40], a[:39])])[0]
    assert abs(sum(r.log_likelihood for r in out) - ll_prefix) < 1e-9
    # the step-0 prior is the initial-phase model at s_0
    np.testing.assert_allclose(out[0].phase_prior, np.exp(inf.initial_log_probs(p, s[:1]))[0],
                               atol=1e-12)


# ------------------------------------------------------------------ forecasts and rollouts
def test_forecast_samples_and_rollout_use_the_features_at_each_state():
    """Nearly noise-free: sampled phase frequencies match the enumerated phase paths whose
    transitions use the direct features at each path's states; the mixture mean is the
    moment approximation (exact one step ahead); the control's rollout is the same code."""
    from star_ros.control.rollout import ModelRollout, rollout_naive
    rng = np.random.default_rng(5)
    p = random_params('star', 3, rng)
    p = p.replace(Sigma=np.array([1e-12 * np.eye(4)] * 3))
    model = StarModel.from_params(p, features=SPEC)
    s_t, future = rng.normal(0, 1, 4), rng.normal(0, 0.5, (3, 2))
    fc = model.forecast(s_t[None], np.zeros((0, 2)), future, n_samples=40000, rng=3)
    marg = np.zeros((3, 3))
    for path in itertools.product(range(3), repeat=3):
        w, s = fc.prior[path[0]], s_t
        for h in range(3):
            if h:
                z = p.W[path[h - 1]] @ ((direct_phi(s[None])[0] - p.feature_mean) / p.feature_scale)
                w *= np.exp(z[path[h]] - logsumexp(z))
            s = p.A[path[h]] @ s + p.B[path[h]] @ future[h] + p.c[path[h]]
        for h in range(3):           # the whole path's probability
            marg[h, path[h]] += w
    freq = np.stack([np.bincount(fc.sample_phases[:, h], minlength=3) / 40000 for h in range(3)])
    assert np.all(np.abs(freq - marg) < 5 * np.sqrt(marg * (1 - marg) / 40000) + 1e-9)
    # the MPC's sampled rollouts (phase paths over the phases' mean dynamics): the same paths
    _, onehot = ModelRollout(p).sampled(s_t, fc.prior, np.broadcast_to(future, (40000, 3, 2)),
                                        np.random.default_rng(4))
    assert np.all(np.abs(onehot.mean(0) - marg) < 5 * np.sqrt(marg * (1 - marg) / 40000) + 1e-9)
    z0 = p.W0 @ ((direct_phi(s_t[None])[0] - p.feature_mean) / p.feature_scale)
    np.testing.assert_allclose(fc.prior, np.exp(z0 - logsumexp(z0)), rtol=1e-10, atol=1e-13)
    # the mean forecast: the phase mixture with the transitions at the mean state, phi(E[s])
    b, s, means, probs = fc.prior, s_t, [], []
    for h in range(3):
        probs.append(b)
        s = sum(b[k] * (p.A[k] @ s + p.B[k] @ future[h] + p.c[k]) for k in range(3))
        means.append(s)
        z = np.einsum('ijd,d->ij', p.W, (direct_phi(s[None])[0] - p.feature_mean) / p.feature_scale)
        b = b @ np.exp(z - logsumexp(z, axis=1, keepdims=True))
    np.testing.assert_allclose(fc.mean, means, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fc.phase_probs, probs, rtol=1e-9, atol=1e-12)
    acts = rng.normal(0, 1, (4, 5, 2))
    got = ModelRollout(p).mixture(s_t, fc.prior, acts)
    for g, r in zip(got, rollout_naive(p, s_t, fc.prior, acts)):
        np.testing.assert_allclose(g, r, rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ model files
def test_model_file_round_trip_is_version_3(tmp_path):
    rng = np.random.default_rng(9)
    p = random_params('star', 3, rng)
    model = StarModel.from_params(p, features=SPEC, state_names=NAMES)
    path = save_model(tmp_path / 'nl.npz', model)
    back = load_model(path)
    assert back.feature_spec_ == SPEC and back.params_.allclose(p, rtol=0, atol=0)
    assert back.file_metadata_['format_version'] == 3
    s, a = rng.normal(0, 1, (8, 4)), rng.normal(0, 1, (7, 2))
    np.testing.assert_array_equal(back.filter((s, a)), model.filter((s, a)))
    # the same document claiming version 2 (what an old reader accepts) is refused
    with np.load(path, allow_pickle=False) as z:
        doc = json.loads(str(z['__metadata__'][()]))
        arrays = {k: z[k] for k in z.files if k != '__metadata__'}
    doc['format_version'] = 2
    np.savez(tmp_path / 'claims2.npz', __metadata__=np.array(json.dumps(doc)), **arrays)
    with pytest.raises(ModelFileError, match='nonlinear terms, which need format version 3'):
        load_model(tmp_path / 'claims2.npz')
