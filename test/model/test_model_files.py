"""Model files: round trip, and refusal of corrupt, truncated, foreign or mismatched files."""
import json

import numpy as np
import pytest

from star_ros.model import (FeatureSpec, ModelFileError, StarModel, filter_init, filter_step,
                            load_model, read_metadata, save_model, synthetic)
from star_ros.model.io import FORMAT_VERSION

NAMES = ['hand_x', 'hand_y', 'desired_x', 'desired_y']


@pytest.fixture(scope='module')
def data():
    feats = FeatureSpec.from_terms([{'diff': ['hand_x', 'desired_x']}, 'hand_y', 'bias'], NAMES)
    p = synthetic.make_params(n=4, m=2, K=3, dynamics='b_only', rng=3, features=feats)
    trajs, labels = synthetic.sample_dataset(p, 8, 50, rng=4)
    return feats, trajs


@pytest.fixture(scope='module', params=['star', 'arhmm'])
def fitted(request, data):
    feats, trajs = data
    m = StarModel(3, transitions=request.param, dynamics='b_only', features=feats,
                  random_state=0, state_names=NAMES, action_names=['push_dx', 'push_dy'],
                  phase_names=['free', 'stiction', 'sliding'], max_iter=20).fit(trajs)
    return m


def _rewrite(src, dst, *, arrays=None, meta=None, drop=()):
    """Copy a model file, replacing arrays / the metadata document."""
    with np.load(src, allow_pickle=False) as z:
        content = {k: z[k] for k in z.files if k not in drop}
    doc = json.loads(str(content['__metadata__'][()]))
    if meta is not None:
        meta(doc)
    content['__metadata__'] = np.array(json.dumps(doc))
    if arrays:
        content.update(arrays)
    with open(dst, 'wb') as f:
        np.savez(f, **content)


def test_round_trip_identical_predictions(tmp_path, data, fitted):
    feats, trajs = data
    path = tmp_path / 'model.npz'
    save_model(path, fitted, metadata={'task_spec': {'task': 'push'}, 'seed': 1})
    m2 = load_model(path)
    assert m2.metadata_ == {'task_spec': {'task': 'push'}, 'seed': 1}
    assert m2.state_names == NAMES and m2.phase_names == ['free', 'stiction', 'sliding']
    assert m2.action_names == ['push_dx', 'push_dy']
    assert m2.features == feats and m2.dynamics == 'b_only' and m2.transitions == fitted.transitions
    assert m2.params_.allclose(fitted.params_, rtol=0, atol=0)
    assert m2.score(trajs) == fitted.score(trajs)
    for tr in trajs[:3]:
        np.testing.assert_array_equal(m2.predict_proba(tr), fitted.predict_proba(tr))
        np.testing.assert_array_equal(m2.filter(tr), fitted.filter(tr))
        np.testing.assert_array_equal(m2.predict(tr), fitted.predict(tr))
    s, a = trajs[0]
    f1, f2 = filter_init(fitted.params_), filter_init(m2.params_)
    for k in range(5):
        r1 = filter_step(fitted.params_, f1, s[k], a[k])
        r2 = filter_step(m2.params_, f2, s[k], a[k])
        np.testing.assert_array_equal(r1.predicted_mean, r2.predicted_mean)
        np.testing.assert_array_equal(r1.predicted_cov, r2.predicted_cov)
        f1, f2 = r1.state, r2.state
    st1, ph1 = fitted.sample(s[0], a, 3, rng=5)
    st2, ph2 = m2.sample(s[0], a, 3, rng=5)
    np.testing.assert_array_equal(st1, st2)
    # inspectable without star_ros: plain npz + JSON, no pickle
    with np.load(path, allow_pickle=False) as z:
        doc = json.loads(str(z['__metadata__'][()]))
        assert set(z.files) >= {'dynamics.A', 'dynamics.B', 'dynamics.Sigma',
                                'features.feature_matrix'}
        assert {'transitions.W', 'initial.W0'} <= set(z.files) if fitted.transitions == 'star' \
            else {'transitions.P', 'initial.pi'} <= set(z.files)
    # linear features: still written as version 2, so older star_ros reads the file
    assert doc['format'] == 'star_ros.model' and doc['format_version'] == 2 < FORMAT_VERSION
    assert doc['n_phases'] == 3 and doc['n_state'] == 4 and doc['n_action'] == 2
    assert doc['feature_spec']['terms'][0] == {'diff': ['hand_x', 'desired_x']}
    assert doc['training_summary']['n_transitions'] == 400
    assert read_metadata(path)['metadata']['seed'] == 1
    # save again from the loaded model: same content
    save_model(tmp_path / 'again.npz', m2)
    assert load_model(tmp_path / 'again.npz').metadata_ == m2.metadata_


def test_refuses_other_version(tmp_path, fitted):
    good = tmp_path / 'good.npz'
    save_model(good, fitted)
    bad = tmp_path / 'v4.npz'
    _rewrite(good, bad, meta=lambda d: d.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(ModelFileError, match=r'v4\.npz: format version 4 is not supported'):
        load_model(bad)
    other = tmp_path / 'other.npz'
    _rewrite(good, other, meta=lambda d: d.update(format='something.else'))
    with pytest.raises(ModelFileError, match="format is 'something.else'"):
        load_model(other)


def test_refuses_wrong_shapes_and_missing_arrays(tmp_path, fitted):
    good = tmp_path / 'good.npz'
    save_model(good, fitted)
    p = fitted.params_
    bad = tmp_path / 'shape.npz'
    _rewrite(good, bad, arrays={'dynamics.B': np.zeros((2, 4, 2))})
    with pytest.raises(ModelFileError, match=r"shape\.npz: array 'B' has shape \(2, 4, 2\), expected \(3, 4, 2\)"):
        load_model(bad)
    bad = tmp_path / 'missing.npz'
    _rewrite(good, bad, drop=('dynamics.Sigma',))
    with pytest.raises(ModelFileError, match="missing array 'Sigma'"):
        load_model(bad)
    bad = tmp_path / 'k.npz'
    _rewrite(good, bad, meta=lambda d: d.update(n_phases=4))
    with pytest.raises(ModelFileError, match=r"expected \(4, 4, 4\)"):
        load_model(bad)
    bad = tmp_path / 'checksum.npz'
    _rewrite(good, bad, arrays={'dynamics.A': p.A + 1e-3})
    with pytest.raises(ModelFileError, match="'A' does not match its checksum"):
        load_model(bad)
    bad = tmp_path / 'group.npz'
    with np.load(good, allow_pickle=False) as z:
        key = next(k for k in z.files if k.startswith('dynamics.B'))
    _rewrite(good, bad, arrays={'initial.B': p.B}, drop=(key,))
    with pytest.raises(ModelFileError, match="'initial.B' belongs to 'dynamics'"):
        load_model(bad)
    bad = tmp_path / 'names.npz'
    _rewrite(good, bad, meta=lambda d: d.update(phase_names=['a', 'b']))
    with pytest.raises(ModelFileError, match='phase_names has 2 entries, expected 3'):
        load_model(bad)
    bad = tmp_path / 'spec.npz'
    _rewrite(good, bad, meta=lambda d: d['feature_spec'].update(terms=['bias', 'hand_y', 'hand_x']))
    with pytest.raises(ModelFileError, match='feature_spec does not match'):
        load_model(bad)
    bad = tmp_path / 'nan.npz'
    S = p.Sigma.copy()
    S[0, 0, 0] = np.nan

    def drop_sums(d):
        d['arrays'] = {}
    _rewrite(good, bad, arrays={'dynamics.Sigma': S}, meta=drop_sums)
    with pytest.raises(ModelFileError, match='invalid parameters .*Sigma contains NaN'):
        load_model(bad)


def test_refuses_truncated_corrupt_and_foreign_files(tmp_path, fitted):
    good = tmp_path / 'good.npz'
    save_model(good, fitted)
    raw = good.read_bytes()
    trunc = tmp_path / 'trunc.npz'
    trunc.write_bytes(raw[:len(raw) // 2])
    with pytest.raises(ModelFileError, match=r'trunc\.npz: (truncated or corrupt|corrupt)'):
        load_model(trunc)
    flipped = tmp_path / 'flip.npz'
    b = bytearray(raw)
    for i in range(200, len(b) - 200, 97):       # damage array data, keep the zip directory
        b[i] ^= 0xFF
    flipped.write_bytes(bytes(b))
    with pytest.raises(ModelFileError, match=r'flip\.npz: '):
        load_model(flipped)
    text = tmp_path / 'text.npz'
    text.write_text('hello')
    with pytest.raises(ModelFileError, match=r'text\.npz: '):
        load_model(text)
    empty = tmp_path / 'empty.npz'
    empty.write_bytes(b'')
    with pytest.raises(ModelFileError, match=r'empty\.npz: '):
        load_model(empty)
    with pytest.raises(ModelFileError, match=r'nope\.npz: no such file'):
        load_model(tmp_path / 'nope.npz')
    plain = tmp_path / 'plain.npz'
    np.savez(plain, A=np.zeros(3))
    with pytest.raises(ModelFileError, match='not a star_ros model file'):
        load_model(plain)
    text = tmp_path / 'notes.npz'
    text.write_text('this is not a model')
    with pytest.raises(ModelFileError, match=r'notes\.npz: .*not an \.npz archive') as info:
        load_model(text)
    assert 'allow_pickle' not in str(info.value)      # never advise loading unsafely
    pickled = tmp_path / 'pickle.npz'
    with open(pickled, 'wb') as f:
        np.savez(f, __metadata__=np.array([{'a': 1}], dtype=object))
    with pytest.raises(ModelFileError, match=r'pickle\.npz: '):
        load_model(pickled)
    badjson = tmp_path / 'json.npz'
    with open(badjson, 'wb') as f:
        np.savez(f, __metadata__=np.array('{not json'))
    with pytest.raises(ModelFileError, match='metadata is not valid JSON'):
        load_model(badjson)


def test_save_refuses_non_json_metadata_and_unfitted(tmp_path, fitted):
    with pytest.raises(ModelFileError, match='not JSON-serializable'):
        save_model(tmp_path / 'x.npz', fitted, metadata={'f': object()})
    assert not (tmp_path / 'x.npz').exists()
    assert not list(tmp_path.glob('*.tmp'))
    with pytest.raises(RuntimeError, match='not fitted'):
        save_model(tmp_path / 'y.npz', StarModel(2))


def test_from_params_model_saves_and_loads(tmp_path):
    p = synthetic.make_params(n=3, m=1, K=2, rng=1)
    m = StarModel.from_params(p)
    save_model(tmp_path / 'fp.npz', m)
    m2 = load_model(tmp_path / 'fp.npz')
    assert m2.params_.allclose(p, rtol=0, atol=0)
    assert m2.features.names == ['s0', 's1', 's2', 'bias']
