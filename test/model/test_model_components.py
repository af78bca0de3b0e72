"""The component interface, the model's bookkeeping and the model-file versions."""
import ast
import os
import pathlib
import stat

import numpy as np
import pytest

from star_ros.model import (INITIAL_MODELS, TRANSITIONS, FeatureSpec, OnlineFilter, StarModel,
                            filter_init, filter_step, load_model, save_model, synthetic)
from star_ros.model import inference as inf

MODEL_DIR = pathlib.Path(__file__).resolve().parents[2] / 'star_ros' / 'model'
FIXTURES = pathlib.Path(__file__).resolve().parents[1] / 'fixtures'


@pytest.fixture(scope='module')
def data():
    truth = synthetic.make_params(n=4, m=2, K=3, rng=1)
    trajs, labels = synthetic.sample_dataset(truth, n_seq=12, T=60, rng=2)
    return truth, trajs


@pytest.fixture(scope='module')
def fitted(data):
    _, trajs = data
    return StarModel(3, random_state=0, max_iter=15, phase_names=['a', 'b', 'c']).fit(trajs)


# ------------------------------------------------------------------ interface and registry
@pytest.mark.parametrize('name', sorted(TRANSITIONS))
def test_every_transitions_component_implements_the_interface(name):
    cls = TRANSITIONS[name]
    assert cls.initial in INITIAL_MODELS
    K, d = 3, 4
    rng = np.random.default_rng(0)
    comp = cls(l2=0.1, pseudocount=0.01)
    init = INITIAL_MODELS[cls.initial](l2=0.1, pseudocount=0.01)
    arrays = {**comp.default_arrays(K, d, bias_index=d - 1), **init.default_arrays(K, d)}
    assert {k: v.shape for k, v in arrays.items()} == {**cls.shapes(K, d), **init.shapes(K, d)}
    phi = np.c_[rng.normal(size=(50, d - 1)), np.ones(50)]
    P = comp.probs(arrays, phi)
    assert P.shape == ((50, K, K) if cls.state_dependent else (K, K))
    np.testing.assert_allclose(P.sum(-1), 1.0)
    np.testing.assert_allclose(np.exp(comp.log_probs(arrays, phi)), P, atol=1e-12)
    # the M-step never lowers expected log-likelihood + prior
    xi = rng.dirichlet(np.ones(K * K), size=50).reshape(50, K, K)
    lp = np.broadcast_to(comp.log_probs(arrays, phi), (50, K, K))
    new = comp.m_step(arrays, phi, xi)
    lp_new = np.broadcast_to(comp.log_probs(new, phi), (50, K, K))
    q0 = float((xi * lp).sum()) + comp.log_prior(arrays)
    q1 = float((xi * lp_new).sum()) + comp.log_prior(new)
    assert q1 >= q0 - 1e-9
    # permutation: the same probabilities under renamed phases
    perm = np.array([2, 0, 1])
    Pp = comp.probs(comp.permute(new, perm), phi)
    Pn = comp.probs(new, phi)
    np.testing.assert_allclose(Pp, Pn[..., perm, :][..., perm], atol=1e-12)
    assert comp.n_free(K, d) > 0


def test_recurrent_transitions_fit_and_round_trip(data, tmp_path):
    _, trajs = data
    m = StarModel(3, transitions='recurrent', random_state=0, max_iter=15).fit(trajs)
    assert not m.monitor_.decreased and m.params_.R.shape == (3, m.params_.n_features)
    assert m.params_.W is None and m.params_.P is None
    save_model(tmp_path / 'r.npz', m)
    m2 = load_model(tmp_path / 'r.npz')
    assert m2.params_.kind == 'recurrent'
    np.testing.assert_array_equal(m2.predict_proba(trajs[0]), m.predict_proba(trajs[0]))
    assert m.n_free_parameters() < StarModel(3).fit(trajs[:4]).n_free_parameters()


def _module_imports(path):
    """(module-level relative imports, names imported) of one file of the package."""
    tree = ast.parse(path.read_text())
    out = []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level:
            out.append((node.level, node.module or '', [a.name for a in node.names]))
    return out


def test_no_import_cycles_and_no_private_names_across_modules():
    files = sorted(MODEL_DIR.rglob('*.py'))
    mod = {f: '.'.join(f.relative_to(MODEL_DIR).with_suffix('').parts) for f in files}
    mod = {f: (m[:-len('.__init__')] if m.endswith('__init__') else m) for f, m in mod.items()}
    graph = {}
    for f, name in mod.items():
        pkg = name.split('.') if f.name == '__init__.py' else name.split('.')[:-1]
        deps = set()
        for level, module, names in _module_imports(f):
            base = pkg[:len(pkg) - (level - 1)] if level > 1 else pkg
            target = '.'.join([p for p in base + module.split('.') if p])
            for n in names:
                assert not n.startswith('_'), f'{f.name} imports the private name {n}'
                sub = f'{target}.{n}' if target else n
                deps.add(sub if sub in mod.values() else target)
        graph[name] = {d for d in deps if d != name and d in mod.values()}
    # depth-first search for a cycle
    state = {}

    def visit(n, stack):
        state[n] = 1
        for d in graph.get(n, ()):
            if state.get(d) == 1:
                raise AssertionError('import cycle: ' + ' -> '.join(stack + [n, d]))
            if d not in state:
                visit(d, stack + [n])
        state[n] = 2
    for n in graph:
        if n not in state:
            visit(n, [])


# ------------------------------------------------------------------ model bookkeeping
def test_fit_leaves_constructor_arguments_and_set_params(data):
    _, trajs = data
    m = StarModel(3, random_state=0, max_iter=5)
    before = {k: v for k, v in m.get_params().items()}
    m.fit(trajs)
    after = m.get_params()
    assert after.keys() == before.keys()
    for k in before:
        assert after[k] is before[k] or after[k] == before[k], k
    assert m.set_params(max_iter=7, tol=1e-3) is m and m.max_iter == 7
    with pytest.raises(ValueError, match='unknown parameter'):
        m.set_params(nonsense=1)
    with pytest.raises(ValueError, match="transitions must be one of"):
        m.set_params(transitions='hmmm')
    clone = StarModel(**m.get_params())
    assert clone.get_params() == m.get_params()


def test_permute_phases_keeps_every_fitted_attribute_consistent(data, fitted):
    _, trajs = data
    m = StarModel(**fitted.get_params()).fit(trajs)
    g = m.predict_proba(trajs[0])
    occ = list(m.training_summary_['phase_occupancy'])
    init_B = m.initial_params_.B.copy()
    order = [2, 0, 1]
    m.permute_phases(order)
    np.testing.assert_allclose(m.predict_proba(trajs[0]), g[:, order], atol=1e-10)
    assert m.training_summary_['phase_occupancy'] == [occ[k] for k in order]
    np.testing.assert_array_equal(m.initial_params_.B, init_B[order])
    assert m.phase_names == ['c', 'a', 'b']
    # occupancy recomputed from the renumbered model agrees
    occ_now = np.concatenate(m.predict_proba(trajs)).sum(0)
    np.testing.assert_allclose(occ_now / occ_now.sum(), m.training_summary_['phase_occupancy'],
                               atol=1e-6)
    m.permute_phases([1, 2, 0], phase_names=['x', 'y', 'z'])
    assert m.phase_names == ['x', 'y', 'z']
    with pytest.raises(ValueError, match='not a permutation'):
        m.permute_phases([0, 0, 1])


def test_raw_transition_weights_preserve_probabilities_without_a_bias(data):
    """Features without a bias column: the standardization constant cannot be folded into a
    weight, so it is returned as a constant and the probabilities are unchanged."""
    _, trajs = data
    names = [f's{i}' for i in range(4)]
    spec = FeatureSpec.from_terms(['s0', {'diff': ['s1', 's2']}], names)
    m = StarModel(3, features=spec, random_state=0, max_iter=10).fit(trajs)
    p = m.params_
    assert np.any(p.feature_mean != 0)
    raw = p.raw_transition_weights()
    assert np.any(raw.W_const != 0)
    s = trajs[0][0]
    phi = spec.transform(s)
    z = np.einsum('ijd,td->tij', raw.W, phi) + raw.W_const
    P = np.exp(z - z.max(-1, keepdims=True))
    P /= P.sum(-1, keepdims=True)
    np.testing.assert_allclose(P, inf.transition_probs(p, s), atol=1e-10)


# ------------------------------------------------------------------ online filter
def test_online_filter_owns_its_arrays_and_equal_copies_cost_the_same(fitted, data):
    _, trajs = data
    s, a = trajs[0]
    arhmm = StarModel(3, transitions='arhmm', random_state=0, max_iter=5).fit(trajs)
    f = arhmm.online_filter()
    res = f.step(s[0], a[0])
    res.phase_prior[:] = 0.0                       # a caller's in-place edit ...
    assert np.all(arhmm.params_.pi > 0)            # ... does not reach the model
    f.reset()
    np.testing.assert_allclose(f.step(s[0], a[0]).phase_prior, arhmm.params_.pi)
    # the wrapper equals the filter object, also for an equal copy of the parameters
    p = fitted.params_
    q = p.copy()
    fs_p, fs_q, f2 = filter_init(p), filter_init(q), OnlineFilter(q)
    for k in range(20):
        r1, r2, r3 = filter_step(p, fs_p, s[k], a[k]), filter_step(q, fs_q, s[k], a[k]), f2.step(s[k], a[k])
        fs_p, fs_q = r1.state, r2.state
        np.testing.assert_array_equal(r1.phase_prior, r2.phase_prior)
        np.testing.assert_array_equal(r1.phase_prior, r3.phase_prior)
    with pytest.raises(ValueError, match='not the ones'):
        filter_step(q, fs_p, s[0], a[0])


# ------------------------------------------------------------------ model files
@pytest.mark.parametrize('name', ['star_full', 'arhmm_b_only'])
def test_version_1_files_still_load_with_identical_results(name):
    m = load_model(FIXTURES / f'model_v1_{name}.npz')
    with np.load(FIXTURES / f'model_v1_{name}_check.npz') as z:
        traj = (z['states'], z['actions'])
        np.testing.assert_allclose(m.log_likelihoods([traj]), z['log_likelihood'], rtol=1e-12)
        np.testing.assert_allclose(m.predict_proba(traj), z['gamma'], atol=1e-12)
    assert m.phase_names == ['first', 'second'] and m.metadata_ == {'made_by': 'v1'}
    assert m.file_metadata_['format_version'] == 1


def test_model_file_gets_the_umask_mode(tmp_path, fitted):
    old = os.umask(0o022)
    try:
        save_model(tmp_path / 'm.npz', fitted)
        os.umask(0o077)
        save_model(tmp_path / 'private.npz', fitted)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / 'm.npz').stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / 'private.npz').stat().st_mode) == 0o600
