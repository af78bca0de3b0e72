"""trainer CLI: bags -> model file with the task spec in its metadata, progress and a report."""
import copy
import subprocess

import numpy as np
import yaml

from ros_helpers import PY, TINY_SPEC, TINY_TYPES, Factory, tiny_stream, write_bag
from star_ros.nodes import trainer


def test_trainer_on_recorded_bags(trained_model, tiny_data):
    proc = trained_model['proc']
    assert proc.returncode == 0, proc.stderr
    assert 'iter' in proc.stderr and 'log-likelihood' in proc.stderr      # progress
    assert '4 episode(s), 160 transitions' in proc.stderr
    out = proc.stdout
    assert 'learned 2 phases' in out and "'slow'" in out and 'occupancy' in out
    assert 'largest transition weights' in out and 'segmentation accuracy' in out
    from star_ros.model import load_model
    from star_ros.taskspec import load_task_spec
    model = load_model(trained_model['path'])
    meta = model.metadata_
    assert load_task_spec(meta['task_spec']).state_names == ['x', 'y']
    assert meta['bags'] == [str(__import__('pathlib').Path(b).resolve()) for b in trained_model['bags']]
    assert [b['episodes'] for b in meta['episodes_per_bag']] == [4, 4]
    assert meta['n_transitions'] == 320 and meta['phase_names'] == ['slow', 'fast']
    # the learned phases separate the two gains of the synthetic task
    from star_ros.model.selection import segmentation_accuracy
    acc = []
    for s, a, lab in tiny_data['episodes']:
        acc.append(segmentation_accuracy(lab, model.predict((s, a)), 2)[0])
    assert np.mean(acc) > 0.9


def test_arhmm_baseline_in_process(tiny_data, tmp_path, capsys):
    out = tmp_path / 'arhmm.npz'
    rc = trainer.main([str(tiny_data['bag']), '--task', str(tiny_data['spec']), '--phases', '2',
                       '--baseline', 'arhmm', '--dynamics', 'full', '--out', str(out), '--quiet',
                       '--max-iter', '30'])
    assert rc == 0
    from star_ros.model import load_model
    m = load_model(out)
    assert m.params_.kind == 'arhmm' and m.metadata_['transitions'] == 'arhmm'
    assert 'transition matrix P' in capsys.readouterr().out


def _err(capsys, argv):
    rc = trainer.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith('trainer: error: '), err
    return err[0]


def test_clear_errors_for_bad_bags(tiny_data, tmp_path, capsys):
    spec = str(tiny_data['spec'])
    out = str(tmp_path / 'm.npz')
    # a bag without the needed topics: the error lists what it contains
    only_cmd = write_bag(tmp_path / 'only_cmd', ((t, n, m) for t, n, m in tiny_stream(
        tiny_data['episodes'][:1], Factory('rosbags')) if t == 'command'),
        {'command': TINY_TYPES['command']})
    e = _err(capsys, [str(only_cmd), '--task', spec, '--out', out])
    assert 'missing topic hand_pose' in e and 'the bag contains /command [sensor_msgs/msg/JointState, 41 msgs]' in e
    # a type mismatch
    bad = copy.deepcopy(TINY_SPEC)
    bad['topics']['command']['type'] = 'geometry_msgs/msg/PoseStamped'
    bad['action'] = [{'name': 'u', 'topic': 'command', 'field': 'position.x'}]
    p = tmp_path / 'bad.yaml'
    p.write_text(yaml.safe_dump(bad))
    e = _err(capsys, [str(tiny_data['bag']), '--task', str(p), '--out', out])
    assert 'topic command has type sensor_msgs/msg/JointState, expected geometry_msgs/msg/PoseStamped' in e
    # not a bag, a truncated bag, a missing bag, a bad spec
    (tmp_path / 'notabag').mkdir()
    (tmp_path / 'notabag' / 'x.txt').write_text('hello')
    assert 'notabag' in _err(capsys, [str(tmp_path / 'notabag'), '--task', spec, '--out', out])
    trunc = write_bag(tmp_path / 'trunc', tiny_stream(tiny_data['episodes'], Factory('rosbags')),
                      TINY_TYPES, 'mcap')
    f = next(trunc.glob('*.mcap'))
    f.write_bytes(f.read_bytes()[:5000])
    e = _err(capsys, [str(trunc), '--task', spec, '--out', out])
    assert 'trunc' in e and ('truncated' in e or 'readable' in e)
    assert 'no such bag' in _err(capsys, [str(tmp_path / 'nope'), '--task', spec, '--out', out])
    assert 'cannot read task spec' in _err(capsys, [str(tiny_data['bag']), '--task',
                                                    str(tmp_path / 'none.yaml'), '--out', out])


def test_help():
    p = subprocess.run([PY, '-m', 'star_ros.nodes.trainer', '--help'], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 0 and '--baseline' in p.stdout and '--restarts' in p.stdout


def test_distributed_training_on_a_two_worker_cluster(tiny_data, tmp_path, capsys):
    """--workers 2: the bags are read by the Dask workers, EM runs sharded; the model file is
    the same kind of file and fits the data as well as the single-process trainer's."""
    import pytest
    pytest.importorskip('distributed')
    import shutil
    from star_ros.model import load_model
    second = tmp_path / 'copy'
    shutil.copytree(tiny_data['bag'], second)
    bags = [str(tiny_data['bag']), str(second)]
    common = ['--task', str(tiny_data['spec']), '--phases', '2', '--seed', '3', '--quiet',
              '--max-iter', '40']
    assert trainer.main([*bags, *common, '--out', str(tmp_path / 'one.npz')]) == 0
    capsys.readouterr()
    assert trainer.main([*bags, *common, '--workers', '2',
                         '--out', str(tmp_path / 'two.npz')]) == 0
    out = capsys.readouterr().out
    assert '2 shards' in out and 'learned 2 phases' in out
    one, two = load_model(tmp_path / 'one.npz'), load_model(tmp_path / 'two.npz')
    assert two.metadata_['n_transitions'] == one.metadata_['n_transitions']
    assert [b['bag'] for b in two.metadata_['episodes_per_bag']] == \
        [str(__import__('pathlib').Path(b).resolve()) for b in bags]
    trajs = [(s, a) for s, a, _ in tiny_data['episodes']]
    assert two.score(trajs) >= one.score(trajs) - 1e-3 * abs(one.score(trajs))
    # a bad bag on a worker: one line, exit 2
    err = _err(capsys, [str(tmp_path / 'nope'), *common, '--workers', '2',
                        '--out', str(tmp_path / 'bad.npz')])
    assert 'nope' in err
