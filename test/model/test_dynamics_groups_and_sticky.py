"""Dynamics groups (switching / shared / observed), the sticky prior and the implausible-phase
check, against brute-force enumeration of all K^T phase paths."""
import itertools
import pathlib

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from star_ros.model import FeatureSpec, StarModel, load_model, save_model, synthetic
from star_ros.model.data import as_trajectories, pack
from star_ros.model.describe import implausible_phases

NAMES = ['rx', 'ry', 'obj', 'force']
GROUPS = [{'name': 'robot', 'states': ['rx', 'ry'], 'across_phases': 'shared'},
          {'name': 'object', 'states': ['obj'], 'across_phases': 'switching', 'dynamics': 'full'},
          {'name': 'sensor', 'states': ['force'], 'across_phases': 'observed'}]
FEATURES = FeatureSpec.from_terms([{'diff': ['obj', 'rx']}, 'force', 'bias'], NAMES)
FIXTURES = pathlib.Path(__file__).resolve().parents[1] / 'fixtures'


@pytest.fixture(scope='module')
def trajs():
    truth = synthetic.make_params(n=4, m=2, K=2, rng=3)
    data, _ = synthetic.sample_dataset(truth, n_seq=6, T=6, rng=4)
    return as_trajectories(data)


def make(K=2, transitions='star', groups=GROUPS, sticky=0.0, **kw):
    return StarModel(K, transitions=transitions, dynamics='b_only', features=FEATURES,
                     state_names=NAMES, dynamics_groups=groups, sticky=sticky,
                     random_state=0, **kw)


# ------------------------------------------------------------------ brute force
def log_terms(p, s, a, rows=None):
    """(logE (T, K), log_pi (K,), logP (T, K, K)) from first principles; ``rows`` restricts
    the emissions to those state rows (their marginal)."""
    T, K = a.shape[0], p.n_phases
    r = np.arange(s.shape[1]) if rows is None else np.asarray(rows)
    logE = np.array([[multivariate_normal((p.A[k] @ s[t] + p.B[k] @ a[t] + p.c[k])[r],
                                          p.Sigma[k][np.ix_(r, r)]).logpdf(s[t + 1][r])
                      for k in range(K)] for t in range(T)])
    phi = ((s @ p.feature_matrix + p.feature_offset) - p.feature_mean) / p.feature_scale
    if p.kind == 'star':
        log_pi = p.W0 @ phi[0] - logsumexp(p.W0 @ phi[0])
        z = np.einsum('ijd,td->tij', p.W, phi[:T])
        logP = z - logsumexp(z, axis=2, keepdims=True)
    else:
        log_pi = np.log(p.pi)
        logP = np.repeat(np.log(p.P)[None], T, 0)
    return logE, log_pi, logP


def enumerate_paths(p, s, a, rows=None):
    """(log-likelihood, gamma (T, K)) by summing over every phase path."""
    logE, log_pi, logP = log_terms(p, s, a, rows)
    T, K = logE.shape
    paths = np.array(list(itertools.product(range(K), repeat=T)))
    lp = log_pi[paths[:, 0]] + logE[np.arange(T), paths].sum(1)
    for t in range(1, T):
        lp += logP[t, paths[:, t - 1], paths[:, t]]
    ll = logsumexp(lp)
    gamma = np.zeros((T, K))
    for t in range(T):
        np.add.at(gamma[t], paths[:, t], np.exp(lp - ll))
    return ll, gamma


def brute_objective(prob, params, trajs):
    return sum(enumerate_paths(params, s, a)[0] for s, a in trajs) + prob.log_prior(params)


def em_objectives(model, trajs, n_iter=6):
    prob = model.em_problem(pack(trajs))
    params = model.initial_parameters(trajs)
    out = []
    for _ in range(n_iter):
        post, _ = prob.e_step(params)
        params = prob.m_step(params, post)
        out.append(brute_objective(prob, params, trajs))
    return prob, params, np.array(out)


# ------------------------------------------------------------------ dynamics groups
def test_groups_give_the_declared_structure(trajs):
    m = make(max_iter=10).fit(trajs)
    p = m.params_
    for k in range(1, 2):           # the shared rows are one model in every phase
        np.testing.assert_array_equal(p.B[k, :2], p.B[0, :2])
        np.testing.assert_array_equal(p.Sigma[k][:2, :2], p.Sigma[0][:2, :2])
        np.testing.assert_array_equal(p.Sigma[k][3, 3], p.Sigma[0][3, 3])
    assert not np.allclose(p.B[0, 2], p.B[1, 2])      # the object's rows switch
    np.testing.assert_array_equal(p.A[:, 3], np.tile(np.eye(4)[3], (2, 1)))  # observed: held
    np.testing.assert_array_equal(p.B[:, 3], 0.0)
    np.testing.assert_array_equal(p.c[:, 3], 0.0)
    np.testing.assert_array_equal(p.A[:, :2, :], np.tile(np.eye(4)[:2], (2, 1, 1)))  # b_only rows
    for k in range(2):              # no noise correlation across groups
        S = p.Sigma[k]
        assert S[0, 2] == S[2, 0] == S[0, 3] == S[2, 3] == 0.0
    assert m.n_free_parameters() < make(groups=None).fit(trajs).n_free_parameters()


def test_shared_and_observed_rows_do_not_move_the_posterior(trajs):
    """Their likelihood is the same under every phase: the posterior equals the one computed
    from the switching rows alone (brute force over the marginal of row 'obj')."""
    m = make(max_iter=10).fit(trajs)
    for s, a in trajs[:3]:
        ll, gamma = enumerate_paths(m.params_, s, a, rows=[2])
        np.testing.assert_allclose(m.predict_proba((s, a)), gamma, atol=1e-9)


@pytest.mark.parametrize('transitions', ['star', 'arhmm'])
def test_em_with_groups_is_monotone_in_the_brute_force_objective(trajs, transitions):
    _, _, obj = em_objectives(make(transitions=transitions), trajs)
    assert np.all(np.diff(obj) >= -1e-7 * np.abs(obj[:-1])), obj


def test_grouped_m_step_is_the_exact_constrained_maximizer(trajs):
    """Q(M-step) >= Q(any perturbation that keeps the groups' structure), with Q from the
    brute-force posterior."""
    model = make()
    prob = model.em_problem(pack(trajs))
    params = model.initial_parameters(trajs)
    post, _ = prob.e_step(params)
    new = prob.m_step(params, post)
    gammas = [enumerate_paths(params, s, a)[1] for s, a in trajs]

    def Q(p):
        tot = prob.dyn.log_prior(p, prob.dd)
        for (s, a), g in zip(trajs, gammas):
            tot += float((g * log_terms(p, s, a)[0]).sum())
        return tot

    best = Q(new)
    rng = np.random.default_rng(0)
    for _ in range(6):
        B, c, S = new.B.copy(), new.c.copy(), new.Sigma.copy()
        B[:, :2] += rng.normal(0, 1e-2, (1, 2, 2))          # shared rows: all phases alike
        B[1, 2] += rng.normal(0, 1e-2, 2)                    # one phase of the switching row
        c[0, 2] += rng.normal(0, 1e-2)
        S[:, 3, 3] *= np.exp(rng.normal(0, 0.05))            # the observed row's variance
        S[0, 2, 2] *= np.exp(rng.normal(0, 0.05))
        assert Q(new.replace(B=B, c=c, Sigma=S)) < best


def test_groups_and_sticky_survive_the_model_file(trajs, tmp_path):
    m = make(sticky=2.0, max_iter=10).fit(trajs)
    save_model(tmp_path / 'g.npz', m)
    m2 = load_model(tmp_path / 'g.npz')
    assert m2.sticky == 2.0
    assert [g['across_phases'] for g in m2.dynamics_groups] == ['shared', 'switching', 'observed']
    assert m2.dynamics_groups[0]['states'] == ['rx', 'ry']
    np.testing.assert_array_equal(m2.predict_proba(trajs[0]), m.predict_proba(trajs[0]))
    assert m2.n_free_parameters() == m.n_free_parameters()
    old = load_model(FIXTURES / 'model_v1_star_full.npz')        # files from before: no groups
    assert old.dynamics_groups is None and old.sticky == 0.0


@pytest.mark.parametrize('bad, message', [
    ([{'states': ['nope']}], 'unknown state'),
    ([{'states': ['rx'], 'across_phases': 'sometimes'}], 'across_phases'),
    ([{'states': ['rx']}, {'states': ['rx']}], 'already in'),
    ([{'states': ['rx'], 'colour': 1}], 'unknown key'),
])
def test_bad_groups_are_refused_with_the_reason(bad, message):
    with pytest.raises(ValueError, match=message):
        make(groups=bad)


# ------------------------------------------------------------------ sticky prior
@pytest.mark.parametrize('transitions', ['star', 'arhmm'])
def test_em_with_the_sticky_prior_is_monotone_in_the_brute_force_objective(trajs, transitions):
    prob, params, obj = em_objectives(make(transitions=transitions, groups=None, sticky=5.0), trajs)
    assert np.all(np.diff(obj) >= -1e-7 * np.abs(obj[:-1])), obj
    assert prob.trans.sticky_log_prior(params.component_arrays, np.r_[0.0, 0.0, 1.0]) < 0


def test_sticky_prior_makes_staying_likelier(trajs):
    loose = make(transitions='arhmm', groups=None, max_iter=20).fit(trajs)
    sticky = make(transitions='arhmm', groups=None, sticky=50.0, max_iter=20).fit(trajs)
    assert np.diag(sticky.params_.P).min() > np.diag(loose.params_.P).min()
    with pytest.raises(ValueError, match='sticky'):
        make(sticky=-1.0)


# ------------------------------------------------------------------ implausible phases
def test_implausible_phases_flags_a_tiny_flickering_phase_with_a_huge_gain(trajs):
    m = make(K=3, groups=None, max_iter=5).fit(trajs)
    B = m.params_.B.copy()
    B[2, 0, 0] = 47.0
    p = m.params_.replace(B=B)
    paths = [np.r_[np.zeros(60, int), [2], np.ones(40, int)]]
    flags = implausible_phases(p, paths, NAMES, ['u', 'v'])
    assert [f['phase'] for f in flags] == [2]
    reasons = ' '.join(flags[0]['reasons'])
    assert 'occupancy 1.0 %' in reasons and 'duration 1.0' in reasons and 'rx/u = 47' in reasons
    assert implausible_phases(m.params_, [np.r_[np.zeros(50, int), np.ones(30, int),
                                                np.full(30, 2)]]) == []
