"""Learning: logistic-regression gradient, EM monotonicity, parameter and phase recovery,
initialization, re-seeding, model selection and redundant-phase merging."""
import numpy as np
import pytest
from scipy.optimize import approx_fprime

from star_ros.model import FeatureSpec, StarModel, StarParams
from star_ros.model import selection, synthetic
from star_ros.model.components import (GaussianDynamics, fit_softmax_regression,
                                       softmax_regression_objective)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope='module')
def star_data():
    """20 sequences x 100 steps from a known 3-phase STAR model (full dynamics)."""
    p = synthetic.make_params(n=6, m=2, K=3, dynamics='full', rng=0)
    trajs, labels = synthetic.sample_dataset(p, 20, 100, rng=1)
    return p, trajs, labels


@pytest.fixture(scope='module')
def fitted_star(star_data):
    p, trajs, labels = star_data
    return StarModel(3, random_state=0).fit(trajs)


def aligned(true_p, model, trajs, labels):
    acc, perm = selection.segmentation_accuracy(labels, model.predict(trajs), 3)
    inv = np.argsort(perm)       # inv[true phase] = learned phase
    return acc, inv


# ------------------------------------------------------------------ logistic regression
def test_softmax_regression_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    N, d, K = 40, 4, 3
    Phi = np.c_[rng.normal(size=(N, d - 1)), np.ones(N)]
    L = rng.dirichlet(np.ones(K), size=N) * rng.uniform(0.1, 1.0, (N, 1))   # soft, unnormalized
    w = rng.normal(size=K * d)
    for l2 in (0.0, 0.7):
        f, g = softmax_regression_objective(w, Phi, L, l2)
        g_fd = approx_fprime(w, lambda v: softmax_regression_objective(v, Phi, L, l2)[0], 1e-6)
        np.testing.assert_allclose(g, g_fd, rtol=1e-5, atol=1e-5)
        # the paper's form: G = S (P - L) with P weighted by the row sums of L
        Z = Phi @ w.reshape(K, d).T
        P = np.exp(Z - Z.max(1, keepdims=True))
        P /= P.sum(1, keepdims=True)
        G = (P * L.sum(1, keepdims=True) - L).T @ Phi + l2 * w.reshape(K, d)
        np.testing.assert_allclose(g, G.ravel(), atol=1e-12)
        ref = -(L * np.log(P)).sum() + 0.5 * l2 * w @ w
        assert abs(f - ref) < 1e-10


def test_softmax_regression_fit_is_stationary_and_never_worse():
    rng = np.random.default_rng(1)
    N, d, K = 300, 3, 3
    Phi = np.c_[rng.normal(size=(N, d - 1)), np.ones(N)]
    Wt = rng.normal(0, 2, (K, d))
    P = np.exp(Phi @ Wt.T)
    P /= P.sum(1, keepdims=True)
    L = np.eye(K)[[rng.choice(K, p=pp) for pp in P]]
    W0 = np.zeros((K, d))
    W = fit_softmax_regression(Phi, L, W0, l2=0.1)
    f0, _ = softmax_regression_objective(W0.ravel(), Phi, L, 0.1)
    f, g = softmax_regression_objective(W.ravel(), Phi, L, 0.1)
    assert f <= f0 and np.abs(g).max() < 1e-3 * N


# ------------------------------------------------------------------ EM monotone
@pytest.mark.parametrize('transitions', ['star', 'arhmm', 'recurrent'])
@pytest.mark.parametrize('dynamics', ['full', 'b_only'])
@pytest.mark.parametrize('K,init', [(3, 'random'), (5, 'kmeans'), (5, 'random')])
def test_em_objective_monotone_on_random_data(transitions, dynamics, K, init):
    """Random walk data that no model fits: the penalized objective never decreases."""
    rng = np.random.default_rng(K + 10 * (init == 'random'))
    trajs = []
    for T in (30, 50, 17, 40, 25, 60):
        a = rng.normal(0, 0.01, (T, 2))
        s = np.cumsum(np.r_[rng.normal(0, 0.05, (1, 4)), rng.normal(0, 0.01, (T, 4))], 0)
        trajs.append((s, a))
    seen = []
    model = StarModel(K, transitions=transitions, dynamics=dynamics, init=init, tol=0.0,
                      max_iter=30, random_state=3)
    model.fit(trajs, callback=lambda it, ll: seen.append((it, ll)))
    mon = model.monitor_
    assert not mon.decreased
    h = np.array(mon.objective_history)
    reseed_its = {e['iteration'] for e in mon.reseeded}
    for i in range(1, len(h)):
        if i - 1 in reseed_its:
            continue   # a re-seed is not an EM step
        assert h[i] >= h[i - 1] - 1e-12 * abs(h[i - 1]), (i, h[i - 1], h[i])
    assert len(h) >= 10
    assert len(mon.history) == len(h) == len(seen)
    assert [it for it, _ in seen] == list(range(len(seen)))
    np.testing.assert_allclose([ll for _, ll in seen], mon.history)
    assert np.all(np.isfinite(h))
    # the reported log-likelihood is the likelihood of the final parameters
    assert abs(model.score(trajs) - mon.history[-1]) < 1e-8 * abs(mon.history[-1])
    # ... and the objective is that plus the log-priors of the regularizers
    prior = h[-1] - mon.history[-1]
    assert prior <= 1e-9 and abs(prior) < 1e-2 * abs(h[-1])


# ------------------------------------------------------------------ recovery
def test_phase_and_parameter_recovery_full(star_data, fitted_star):
    p, trajs, labels = star_data
    model = fitted_star
    acc, inv = aligned(p, model, trajs, labels)
    assert acc >= 0.95, acc
    q = model.params_
    for k in range(3):
        j = inv[k]
        np.testing.assert_allclose(q.A[j], p.A[k], atol=0.03)
        np.testing.assert_allclose(q.B[j], p.B[k], atol=0.05)
        np.testing.assert_allclose(q.c[j], p.c[k], atol=1e-3)
        # covariance within 25 % (relative Frobenius)
        err = np.linalg.norm(q.Sigma[j] - p.Sigma[k]) / np.linalg.norm(p.Sigma[k])
        assert err < 0.25, (k, err)
    # the fit explains the data at least as well as the truth (training set)
    true_model = StarModel.from_params(p)
    assert model.score(trajs) >= true_model.score(trajs) - 1.0
    assert model.monitor_.converged


def test_heldout_likelihood_at_level_of_truth(star_data, fitted_star):
    p, _, _ = star_data
    test, _ = synthetic.sample_dataset(p, 10, 100, rng=99)
    true_model = StarModel.from_params(p)
    gap = (true_model.score(test) - fitted_star.score(test)) / 1000     # nats per transition
    # an ML fit with k free parameters on N samples loses ~k/(2N) per held-out sample
    expected = fitted_star.n_free_parameters() / (2 * 2000)
    assert gap < 2 * expected, (gap, expected)


def test_phase_recovery_b_only_paper_setting():
    p = synthetic.make_params(n=4, m=2, K=3, dynamics='b_only', rng=5)
    trajs, labels = synthetic.sample_dataset(p, 20, 100, rng=6)
    model = StarModel(3, dynamics='b_only', random_state=0).fit(trajs)
    acc, inv = aligned(p, model, trajs, labels)
    assert acc >= 0.95
    np.testing.assert_array_equal(model.params_.A, np.repeat(np.eye(4)[None], 3, 0))
    for k in range(3):
        np.testing.assert_allclose(model.params_.B[inv[k]], p.B[k], atol=0.05)
    assert np.all(model.params_.c == 0)


def test_random_init_and_restarts_keep_the_best(star_data):
    p, trajs, labels = star_data
    model = StarModel(3, init='random', n_restarts=3, random_state=2, max_iter=100).fit(trajs)
    objs = model.training_summary_['restart_objectives']
    assert len(objs) == 3
    assert abs(model.monitor_.objective_history[-1] - max(objs)) < 1e-9 * abs(max(objs))
    assert np.isfinite(model.score(trajs))


def test_star_and_arhmm_from_identical_initial_parameters(star_data):
    p, trajs, labels = star_data
    star = StarModel(3, random_state=0, max_iter=0)
    init = star.initial_parameters(trajs)
    a_init = star.arhmm_init_params(init, trajs)
    assert a_init.kind == 'arhmm'
    for name in ('A', 'B', 'c', 'Sigma'):
        np.testing.assert_array_equal(getattr(a_init, name), getattr(init, name))
    np.testing.assert_allclose(a_init.P.sum(1), 1.0)
    s = StarModel(3, init_params=init).fit(trajs)
    a = StarModel(3, transitions='arhmm').fit(trajs, init_params=a_init)
    np.testing.assert_array_equal(s.initial_params_.B, a.initial_params_.B)
    assert s.training_summary_['init'] == 'init_params'
    # the data-free conversion keeps the dynamics too
    a2 = init.as_arhmm()
    np.testing.assert_array_equal(a2.B, init.B)
    np.testing.assert_allclose(a2.P.sum(1), 1.0)
    # on STAR data, STAR predicts held-out data better than the ARHMM
    test, _ = synthetic.sample_dataset(p, 10, 100, rng=50)
    assert s.score(test) > a.score(test)
    with pytest.raises(ValueError, match='arhmm parameters but transitions'):
        StarModel(3).fit(trajs, init_params=a_init)


def test_empty_phase_is_reseeded_not_nan(star_data):
    """A phase that explains nothing gets re-seeded from the worst-explained samples."""
    p, trajs, labels = star_data
    init = StarModel(3, random_state=0).initial_parameters(trajs)
    # phase 2 becomes absurd: far-off offset, tiny noise -> zero responsibility
    c = init.c.copy()
    c[2] += 10.0
    Sig = init.Sigma.copy()
    Sig[2] = np.eye(6) * 1e-8
    bad = init.replace(c=c, Sigma=Sig)
    model = StarModel(3, init_params=bad, max_iter=60, random_state=0).fit(trajs)
    ev = model.monitor_.reseeded
    assert ev and ev[0]['phase'] == 2 and ev[0]['iteration'] == 0
    q = model.params_
    assert all(np.all(np.isfinite(getattr(q, k))) for k in ('A', 'B', 'c', 'Sigma', 'W', 'W0'))
    occ = np.array(model.training_summary_['phase_occupancy'])
    assert occ.min() > 0.05
    acc, _ = aligned(p, model, trajs, labels)
    assert acc >= 0.9


def test_covariance_floor_is_relative_to_the_data_scale():
    """A state dimension without noise (desired position = previous + action) must not make
    the likelihood blow up, in metres or in millimetres."""
    rng = np.random.default_rng(4)
    trajs = []
    for _ in range(5):
        a = np.full((30, 1), 0.01)
        s = np.zeros((31, 2))
        for t in range(30):
            s[t + 1, 0] = s[t, 0] + a[t, 0]                    # exact: no noise at all
            s[t + 1, 1] = s[t, 1] + 0.5 * a[t, 0] + rng.normal(0, 1e-3)
        trajs.append((s, a))
    lls = []
    for scale in (1.0, 1000.0):
        tr = [(s * scale, a * scale) for s, a in trajs]
        m = StarModel(2, dynamics='b_only', random_state=0).fit(tr)
        S = m.params_.Sigma
        assert np.all(np.isfinite(S)) and np.all(np.linalg.eigvalsh(S) > 0)
        # floor = cov_floor * mean square step of that dimension (1e-4 * (0.01 * scale)^2)
        assert np.all(S[:, 0, 0] >= 0.99e-4 * (0.01 * scale) ** 2)
        lls.append(m.score(tr) + 150 * 2 * np.log(scale))      # log-density changes by units
    assert abs(lls[0] - lls[1]) < 1e-3 * abs(lls[0])


def test_dynamics_covariance_floor_is_the_constrained_maximizer():
    rng = np.random.default_rng(0)
    C = np.cov(rng.normal(size=(3, 50)))
    C[0] *= 1e-6
    C[:, 0] *= 1e-6
    floor = np.array([1e-3, 1e-3, 1e-3])
    S = GaussianDynamics.floor_cov(C, floor)
    assert np.all(np.linalg.eigvalsh(S / np.sqrt(np.outer(floor, floor))) >= 1 - 1e-9)

    def f(Sig):
        return -np.linalg.slogdet(Sig)[1] - np.trace(np.linalg.solve(Sig, C))
    for _ in range(200):   # random feasible perturbations never do better
        E = rng.normal(size=(3, 3)) * 1e-4
        T = S + E @ E.T
        assert f(T) <= f(S) + 1e-9


# ------------------------------------------------------------------ selection
def test_segmentation_accuracy_hungarian():
    true = np.array([0, 0, 1, 1, 2, 2, 2])
    pred = np.array([2, 2, 0, 0, 1, 1, 0])
    acc, perm = selection.segmentation_accuracy(true, pred, 3)
    assert acc == pytest.approx(6 / 7)
    np.testing.assert_array_equal(perm, [1, 2, 0])
    acc2, perm2 = selection.segmentation_accuracy([true[:3], true[3:]], [pred[:3], pred[3:]], 3)
    assert acc2 == acc
    acc3, perm3 = selection.segmentation_accuracy(true, np.array([0, 0, 1, 1, 3, 3, 3]))
    assert acc3 == 1.0 and perm3[2] == -1


def test_bic_and_cross_validation_prefer_the_true_K():
    p = synthetic.make_params(n=3, m=2, K=2, dynamics='b_only', rng=11)
    trajs, _ = synthetic.sample_dataset(p, 9, 60, rng=12)
    cv = selection.cross_validate_n_phases(trajs, [1, 2], n_folds=3, dynamics='b_only',
                                           max_iter=50, random_state=0, n_restarts=1)
    assert cv.best_n_phases == 2 and cv['best'] == 2
    assert cv.best_bic_n_phases == 2
    assert set(cv.mean_loglik) == {1, 2} and len(cv.fold_loglik[2]) == 3
    m1 = StarModel(1, dynamics='b_only').fit(trajs)
    m2 = StarModel(2, dynamics='b_only', random_state=0).fit(trajs)
    assert selection.bic(m2, trajs) < selection.bic(m1, trajs)


def test_redundant_phase_detected_and_merged(star_data):
    """The paper's K=4 case: a phase split in two copies that alternate step to step."""
    p, trajs, labels = star_data
    d = p.n_features
    idx = [0, 1, 2, 2]
    W = np.zeros((4, 4, d))
    W0 = np.zeros((4, d))
    for i in range(4):
        for j in range(4):
            W[i, j] = p.W[idx[i], idx[j]]
    W0[:] = p.W0[idx]
    W[2, 2, -1] -= 3.0          # the copies hand over to each other at every step
    W[3, 3, -1] -= 3.0
    rng = np.random.default_rng(0)
    B = p.B[idx].copy()
    B[3] += rng.normal(0, 1e-3, B[3].shape)
    p4 = StarParams.create(kind='star', A=p.A[idx], B=B, c=p.c[idx], Sigma=p.Sigma[idx],
                           W=W, W0=W0, feature_matrix=p.feature_matrix,
                           feature_offset=p.feature_offset)
    m4 = StarModel.from_params(p4, max_iter=30)
    red = selection.find_redundant_phases(m4, trajs)
    assert red and red[0]['phases'] == (2, 3) and red[0]['switch_rate'] > 0.3
    allp = selection.find_redundant_phases(m4, trajs, return_all=True)
    assert len(allp) == 6 and sum(r['redundant'] for r in allp) == len(red)
    m3 = m4.merge_phases(2, 3, trajs)
    rep = m3.merge_report_
    assert m3.n_phases == 3 and rep['merged'] == [2, 3]
    assert rep['bic_after'] < rep['bic_before']
    acc, _ = aligned(p, m3, trajs, labels)
    assert acc >= 0.95
    merged, reports = selection.merge_redundant_phases(m4, trajs)
    assert merged.n_phases == 3 and len(reports) == 1
    # nothing redundant in a good 3-phase fit
    assert selection.find_redundant_phases(StarModel.from_params(p), trajs) == []


def test_fitted_attributes_and_names(star_data, fitted_star):
    m = fitted_star
    assert m.params_.kind == 'star' and m.n_state_ == 6 and m.n_action_ == 2
    mean, scale = m.feature_scaling_
    assert mean.shape == scale.shape == (7,) and scale[-1] == 1.0 and mean[-1] == 0.0
    assert m.phase_names == m.phase_names_ == ['phase0', 'phase1', 'phase2']
    assert m.state_names == m.state_names_ == [f's{i}' for i in range(6)]
    assert m.feature_spec_.names[-1] == 'bias'
    # fit leaves the constructor arguments as given
    given = m.get_params()
    assert given['features'] is None and given['phase_names'] is None
    assert given['state_names'] is None and given['offset'] is None and m.offset_ is True
    assert m.monitor_.history and m.monitor_.n_iter >= 1
    assert m.training_summary_['n_transitions'] == 2000


def test_feature_spec_terms_and_errors():
    names = ['hand_x', 'hand_y', 'desired_x', 'desired_y', 'box_x']
    fs = FeatureSpec.from_terms([{'diff': ['hand_x', 'desired_x']}, {'state': 'box_x'}, 'hand_y',
                                 'bias'], names)
    s = np.array([1.0, 2.0, 0.25, 0.0, 5.0])
    np.testing.assert_allclose(fs.transform(s), [0.75, 5.0, 2.0, 1.0])
    assert fs.names == ['hand_x-desired_x', 'box_x', 'hand_y', 'bias']
    assert FeatureSpec.from_dict(fs.to_dict()) == fs
    assert FeatureSpec.from_arrays(fs.matrix, fs.offset, names) == fs
    with pytest.raises(ValueError, match=r"features\[1\]: unknown state name 'nope'"):
        FeatureSpec.from_terms(['bias', {'state': 'nope'}], names)
    with pytest.raises(ValueError, match=r'features\[0\]: diff needs exactly two'):
        FeatureSpec.from_terms([{'diff': ['hand_x']}], names)
    with pytest.raises(ValueError, match='cannot parse term'):
        FeatureSpec.from_terms([{'weird': 1}], names)


def test_permute_phases_and_time_order(star_data, fitted_star):
    from star_ros.model.model import permute_phases
    p, trajs, labels = star_data
    m = fitted_star
    batch, post = m.posterior(trajs)
    np.testing.assert_array_equal(StarModel.time_order(batch, post.gamma), [0, 1, 2])
    perm = [2, 0, 1]
    m2 = StarModel.from_params(permute_phases(m.params_, perm))
    assert abs(m2.score(trajs) - m.score(trajs)) < 1e-9 * abs(m.score(trajs))
    np.testing.assert_allclose(m2.predict_proba(trajs[0]), m.predict_proba(trajs[0])[:, perm],
                               atol=1e-10)
    with pytest.raises(ValueError, match='not a permutation'):
        permute_phases(m.params_, [0, 0, 1])


def test_phase_order_from_labels_renumbers_after_the_ground_truth(star_data, fitted_star):
    from types import SimpleNamespace

    from star_ros.model.model import permute_phases
    p, trajs, labels = star_data
    scrambled = StarModel.from_params(permute_phases(fitted_star.params_, [1, 2, 0]))
    labelled = [SimpleNamespace(states=s, actions=a, labels=lab)
                for (s, a), lab in zip(trajs, labels)]
    order = selection.phase_order_from_labels(scrambled, labelled)
    renamed = StarModel.from_params(permute_phases(scrambled.params_, order))
    pred = np.concatenate(renamed.predict(trajs))
    assert np.mean(pred == np.concatenate(labels)) >= 0.95   # phase i is now label i
    np.testing.assert_array_equal(np.sort(order), [0, 1, 2])


def push_episodes(n, rng, T=30):
    """The paper's pushing task in 1-D: free -> stiction -> sliding, constant 1 cm pushes.

    State [hand_x, desired_x, box_x]; the hand follows the impedance set-point until it
    touches the box, then stays while the set-point runs ahead (force ~ desired - hand)
    until the force exceeds the stiction threshold, then hand and box slide together.
    """
    trajs, labels = [], []
    for _ in range(n):
        s = np.zeros((T + 1, 3))
        s[0] = [0.0, 0.0, rng.uniform(0.05, 0.12)]
        a = np.full((T, 1), 0.01)
        lab = np.zeros(T, dtype=int)
        phase = 0
        for t in range(T):
            hand, des, box = s[t]
            if phase == 0 and box - hand < 0.005:
                phase = 1
            elif phase == 1 and des - hand > 0.04:
                phase = 2
            lab[t] = phase
            nxt = np.array([hand, des + a[t, 0], box])
            if phase == 0:
                nxt[0] += a[t, 0]
            elif phase == 2:
                nxt[0] += a[t, 0]
                nxt[2] += a[t, 0]
            s[t + 1] = nxt + rng.normal(0, 1e-3, 3) * [1, 0.1, 1]
        trajs.append((s, a))
        labels.append(lab)
    return trajs, labels


def test_push_task_star_b_only_segments_in_time_order_and_beats_arhmm():
    rng = np.random.default_rng(0)
    names = ['hand_x', 'desired_x', 'box_x']
    feats = FeatureSpec.from_terms([{'diff': ['hand_x', 'desired_x']},
                                    {'diff': ['box_x', 'hand_x']}, 'bias'], names)
    train, labels = push_episodes(10, rng)
    test, test_labels = push_episodes(10, rng)
    star = StarModel(3, dynamics='b_only', features=feats, random_state=0,
                     phase_names=['free', 'stiction', 'sliding']).fit(train)
    acc, perm = selection.segmentation_accuracy(test_labels, star.predict(test), 3)
    assert acc >= 0.95
    np.testing.assert_array_equal(perm, [0, 1, 2])          # time order = free, stiction, sliding
    B = star.params_.B[:, :, 0]
    np.testing.assert_allclose(B, [[1, 1, 0], [0, 1, 0], [1, 1, 1]], atol=0.1)
    a0 = star.initial_params_.as_arhmm(train)
    arhmm = StarModel(3, transitions='arhmm', dynamics='b_only', features=feats).fit(
        train, init_params=a0)
    assert star.score(test) > arhmm.score(test)
    # paper Fig. 4: sampled forward from s_0 only, STAR predicts the box better at the end
    err = {}
    for name, m in (('star', star), ('arhmm', arhmm)):
        e = []
        for s, a in test:
            states, _ = m.sample(s[0], a, 50, rng=1)
            e.append(np.sqrt(np.mean((states[:, -1, 2] - s[-1, 2]) ** 2)))
        err[name] = np.mean(e)
    assert err['star'] < err['arhmm']


def test_raw_transition_weights_give_the_same_probabilities(fitted_star, star_data):
    p = fitted_star.params_
    _, trajs, _ = star_data
    s = trajs[0][0]
    Wr, W0r, Wc, W0c = p.raw_transition_weights()
    assert not Wc.any() and not W0c.any()          # folded into the bias column
    phi_raw = s @ p.feature_matrix + p.feature_offset
    from star_ros.model import inference as inf
    z = np.einsum('ijd,td->tij', Wr, phi_raw) + Wc
    P = np.exp(z - z.max(-1, keepdims=True))
    P /= P.sum(-1, keepdims=True)
    np.testing.assert_allclose(P, inf.transition_probs(p, s), atol=1e-10)
    z0 = W0r @ phi_raw[0] + W0c
    np.testing.assert_allclose(np.exp(z0 - z0.max()) / np.exp(z0 - z0.max()).sum(),
                               np.exp(inf.initial_log_probs(p, s[:1])[0]), atol=1e-10)


def test_arhmm_start_without_transitions_does_not_depend_on_feature_order():
    """Trajectories of one transition each carry no transition samples: the ARHMM start then
    takes STAR's transition probabilities at the mean features (as ``as_arhmm()``), wherever
    the bias column sits (it used to take the weights of the last column, bias or not)."""
    from star_ros.model.em import arhmm_params_from_star
    from star_ros.model.data import pack, as_trajectories
    p = synthetic.make_params(n=4, m=2, K=3, rng=3)
    d = p.n_features
    rng = np.random.default_rng(4)
    p = p.replace(W=rng.normal(size=p.W.shape))
    perm = np.r_[d - 1, np.arange(d - 1)]             # the same model, bias column first
    q = p.replace(W=p.W[..., perm], W0=p.W0[:, perm], feature_matrix=p.feature_matrix[:, perm],
                  feature_offset=p.feature_offset[perm], feature_mean=p.feature_mean[perm],
                  feature_scale=p.feature_scale[perm])
    trajs, _ = synthetic.sample_dataset(p, 5, 1, rng=5)
    batch = pack(as_trajectories(trajs))
    P_last, P_first = (arhmm_params_from_star(x, batch).P for x in (p, q))
    np.testing.assert_allclose(P_first, P_last, rtol=1e-12)
    np.testing.assert_allclose(P_last, p.as_arhmm().P, rtol=1e-12)
