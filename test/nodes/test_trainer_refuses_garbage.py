"""The trainer does not train on garbage: MCAP chunk CRCs written and checked (a seeded corpus
of byte flips), values screened (a flipped byte in sqlite3 data, 1e6 and 1e300 glitches,
NaN), data standing still, absurd fitted parameters: one line each, no model written."""
import random
import sqlite3
import struct

import numpy as np
import pytest

from ros_helpers import TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag
from star_ros import bags as bagio
from star_ros.bags.mcap import scan_mcap
from star_ros.nodes import trainer


def _episodes(seed=11, n=4):
    rng = np.random.default_rng(seed)
    return [tiny_episode(rng, T=40) for _ in range(n)]


def _bag(path, eps, storage='sqlite3'):
    return write_bag(path, tiny_stream(eps, Factory('rosbags')), TINY_TYPES, storage)


def _decoded(bag):
    return [(m.topic, m.log_time_ns, repr(m.msg)) for m in bagio.read_messages(bag)]


def _chunk_crcs(f):
    """(offset of the chunk's data, its length, its CRC field) of every chunk record."""
    buf = f.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(buf):
        op, n = buf[pos], struct.unpack_from('<Q', buf, pos + 1)[0]
        if op == 0x06:
            crc = struct.unpack_from('<I', buf, pos + 9 + 24)[0]
            clen = struct.unpack_from('<I', buf, pos + 9 + 28)[0]
            data_at = pos + 9 + 28 + 4 + clen + 8
            out.append((data_at, pos + 9 + n - data_at, crc))
        pos += 9 + n
    return out


def test_mcap_chunks_carry_crcs_and_a_flip_inside_one_is_refused(tmp_path):
    bag = _bag(tmp_path / 'm', _episodes(), 'mcap')
    f = next(bag.glob('*.mcap'))
    chunks = _chunk_crcs(f)
    assert chunks and all(crc != 0 for _, _, crc in chunks)
    data_at, length, _ = chunks[0]
    raw = bytearray(f.read_bytes())
    raw[data_at + length // 2] ^= 0x10
    f.write_bytes(bytes(raw))
    assert any('chunk CRC mismatch' in p for p in scan_mcap(f).problems)
    with pytest.raises(bagio.BagError, match='chunk CRC mismatch'):
        _decoded(bag)


def test_the_official_mcap_reader_validates_our_crcs(tmp_path):
    mcap_reader = pytest.importorskip('mcap.reader')
    bag = _bag(tmp_path / 'm', _episodes(), 'mcap')
    with open(next(bag.glob('*.mcap')), 'rb') as fh:
        n = sum(1 for _ in mcap_reader.make_reader(fh, validate_crcs=True).iter_messages())
    assert n == sum(c for _, c in bagio.bag_topics(bag).values())


def test_seeded_byte_flips_in_an_mcap_bag_never_read_as_changed_data(tmp_path):
    """200 single-byte flips anywhere in the file: refused in one line, or read identically."""
    bag = _bag(tmp_path / 'm', _episodes(), 'mcap')
    f = next(bag.glob('*.mcap'))
    intact, good = f.read_bytes(), _decoded(bag)
    rng = random.Random(4)
    outcome = {'refused': 0, 'identical': 0}
    for _ in range(200):
        raw = bytearray(intact)
        i = rng.randrange(len(raw))
        raw[i] ^= 1 << rng.randrange(8)
        f.write_bytes(bytes(raw))
        try:
            got = _decoded(bag)
        except bagio.BagError as exc:
            assert '\n' not in str(exc)
            outcome['refused'] += 1
            continue
        assert got == good, f'flip at byte {i} read as changed data'
        outcome['identical'] += 1
    print(f'mcap flips (seed 4): {outcome}')
    assert outcome['refused'] > 100


def _train(capsys, bag, spec, out, *extra):
    rc = trainer.main([str(bag), '--task', str(spec), '--phases', '2', '--out', str(out),
                       '--quiet', '--max-iter', '15', *extra])
    cap = capsys.readouterr()
    return rc, cap.err.strip().splitlines()


def _flip_sqlite_value(bag, value: float):
    """Flip one exponent bit of the float64 ``value`` in the hand_pose message holding it."""
    db = sqlite3.connect(next(bag.glob('*.db3')))
    needle = struct.pack('<d', value)
    tid = db.execute("SELECT id FROM topics WHERE name='/hand_pose'").fetchone()[0]
    for mid, data in db.execute('SELECT id, data FROM messages WHERE topic_id=?', (tid,)):
        at = bytes(data).find(needle)
        if at >= 0:
            data = bytearray(data)
            data[at + 7] ^= 0x40               # the exponent's top bit: |v| < 1 -> ~1e307
            db.execute('UPDATE messages SET data=? WHERE id=?', (bytes(data), mid))
            db.commit()
            db.close()
            return struct.unpack_from('<d', data, at)[0]
    raise AssertionError('value not found')


def test_a_flipped_byte_in_sqlite3_data_is_refused_naming_topic_field_and_stamp(
        tmp_path, tiny_data, capsys):
    eps = _episodes()
    bag = _bag(tmp_path / 's', eps)
    assert 0 < eps[1][0][3, 0] < 1
    glitch = _flip_sqlite_value(bag, eps[1][0][3, 0])
    assert np.isfinite(glitch) and abs(glitch) > 1e300
    out = tmp_path / 'm.npz'
    rc, err = _train(capsys, bag, tiny_data['spec'], out)
    assert rc == 2 and len(err) == 1 and not out.exists(), err
    assert 'x (topic hand_pose, field position.x)' in err[0] and 'at stamp' in err[0]
    assert '1 value(s)' in err[0] and '--outliers' in err[0]
    rc, err = _train(capsys, bag, tiny_data['spec'], out, '--outliers', 'drop-episode')
    assert rc == 0 and out.exists() and 'dropped' in err[0], err
    from star_ros.model import load_model
    assert load_model(out).metadata_['n_transitions'] == 3 * 40


@pytest.mark.parametrize('glitch', [1e6, 1e300, -1e300])
def test_glitches_are_refused_and_never_end_in_a_traceback(tmp_path, tiny_data, capsys, glitch):
    eps = _episodes()
    eps[2][0][10, 0] = glitch
    bag = _bag(tmp_path / 'g', eps)
    out = tmp_path / 'm.npz'
    rc, err = _train(capsys, bag, tiny_data['spec'], out)
    assert rc == 2 and len(err) == 1 and 'x (topic hand_pose, field position.x)' in err[0], err
    # trained on anyway: it fits (1e6) or fails in one line, never a traceback or absurd model
    rc, err = _train(capsys, bag, tiny_data['spec'], out, '--outliers', 'warn')
    assert 'warning' in err[0]
    if rc == 2:
        assert len(err) == 2 and err[1].startswith('trainer: error: ') and not out.exists(), err
    else:
        assert rc == 0
        from star_ros.model import load_model
        from star_ros.training.screening import parameter_problems
        assert not parameter_problems(load_model(out).params_)


def test_nan_is_refused_by_default_and_skipped_on_request(tmp_path, tiny_data, capsys):
    eps = _episodes()
    eps[0][0][5, 1] = np.nan
    bag = _bag(tmp_path / 'n', eps)
    out = tmp_path / 'm.npz'
    rc, err = _train(capsys, bag, tiny_data['spec'], out)
    assert rc == 2 and len(err) == 1 and not out.exists(), err
    assert '1 message(s) with NaN/inf' in err[0] and 'hand_pose: y (position.y) = nan' in err[0]
    assert 'at stamp' in err[0] and str(bag) in err[0]
    rc, err = _train(capsys, bag, tiny_data['spec'], out, '--non-finite', 'skip')
    assert rc == 0 and out.exists() and 'skipped (--non-finite skip)' in err[0], err


def test_a_huge_phase_count_is_one_line(tiny_data, tmp_path, capsys):
    rc = trainer.main([str(tiny_data['bag']), '--task', str(tiny_data['spec']), '--phases',
                       str(10 ** 18), '--out', str(tmp_path / 'm.npz'), '--quiet'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == ['trainer: error: --phases: must be in [1, 64], not '
                               f'{10 ** 18}'], err


def test_a_robot_standing_still_is_one_line(tmp_path, tiny_data, capsys):
    eps = [(np.ones_like(s) * 0.3, a, lab) for s, a, lab in _episodes()]
    bag = _bag(tmp_path / 'c', eps)
    rc, err = _train(capsys, bag, tiny_data['spec'], tmp_path / 'm.npz')
    assert rc == 2 and len(err) == 1 and 'constant' in err[0], err


def test_kmeans_on_identical_residuals_falls_back_instead_of_raising():
    from star_ros.model import StarModel
    rng = np.random.default_rng(0)
    trajs = [(np.zeros((31, 2)), rng.uniform(size=(30, 1))) for _ in range(3)]
    m = StarModel(n_phases=3, random_state=0, max_iter=3).fit(trajs)   # no ClusterError
    assert m.monitor_.n_iter >= 1


def test_absurd_parameters_are_named():
    from star_ros.model import StarModel
    from star_ros.training.screening import parameter_problems
    trajs = [(s, a) for s, a, _ in _episodes()]
    m = StarModel(n_phases=2, random_state=0, max_iter=5).fit(trajs)
    assert parameter_problems(m.params_) == []
    B = np.array(m.params_.B)
    B[1, 0, 0] = 3.8e32
    assert 'B has an entry of 3.8e+32' in parameter_problems(m.params_.replace(B=B))[0]
    S = np.array(m.params_.Sigma)
    S[0] = np.diag([1.0, 1e-20])
    assert 'condition number' in ' '.join(parameter_problems(m.params_.replace(Sigma=S)))


def test_the_estimator_refuses_a_model_with_absurd_parameters(tmp_path, tiny_model):
    """A model file written by other means (an older trainer) with a B entry of 3.8e32."""
    from star_ros.model import load_model, save_model
    from star_ros.nodes.estimator.model import load_for_estimation
    from star_ros.nodes.runtime import StartupError
    m = load_model(tiny_model)
    load_for_estimation(str(tiny_model))                  # the sane model loads
    B = np.array(m.params_.B)
    B[0, 0, 0] = 3.8e32
    m.params_ = m.params_.replace(B=B)
    bad = tmp_path / 'absurd.npz'
    save_model(bad, m, metadata=m.metadata_)
    with pytest.raises(StartupError, match='absurd parameters .*B has an entry of 3.8e\\+32'):
        load_for_estimation(str(bad))
