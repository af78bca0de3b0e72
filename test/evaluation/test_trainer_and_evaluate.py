"""The trainer as a user's tool: --phases auto, --labels-file, phase names, and `evaluate`
(both CLIs as subprocesses on small synthetic bags), plus the pieces they are made of."""
import json
import subprocess

import numpy as np
import pytest
import yaml

from ros_helpers import PY, TINY_SPEC, TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag
from star_ros.evaluation.labels_file import LabelsFileError, labels_at_steps, read_labels_file
from star_ros.model.scores import segmentation_scores

T0, DT, GAP = 1_000_000_000, 100_000_000, 2_000_000_000


@pytest.fixture(scope='module')
def unlabelled(tmp_path_factory):
    """A TINY_SPEC bag without the labels topic, the spec, and the labels as a CSV file."""
    d = tmp_path_factory.mktemp('tools')
    rng = np.random.default_rng(7)
    eps = [tiny_episode(rng, T=40) for _ in range(6)]
    types = {k: v for k, v in TINY_TYPES.items() if k != 'true_phase'}
    bag = write_bag(d / 'bag', tiny_stream(eps, Factory('rosbags'), labels=False), types)
    spec = d / 'tiny.yaml'
    spec.write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    rows, t = ['stamp_ns,phase'], T0
    for _, a, lab in eps:
        for k in range(len(a) + 1):
            if k < len(a):
                rows.append(f'{t},{["slow", "fast"][lab[k]]}')
            t += DT
        t += GAP
    labels = d / 'labels.csv'
    labels.write_text('\n'.join(rows) + '\n')
    return {'dir': d, 'bag': bag, 'spec': spec, 'labels': labels, 'episodes': eps}


def run(module, *args, timeout=300):
    return subprocess.run([PY, '-m', module, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_phases_auto_chooses_two_and_names_neutrally(unlabelled):
    out = unlabelled['dir'] / 'auto.npz'
    proc = run('star_ros.nodes.trainer', unlabelled['bag'], '--task', unlabelled['spec'],
               '--phases', 'auto', '--phases-range', 1, 3, '--cv-folds', 3, '--max-iter', 20,
               '--out', out, '--quiet')
    assert proc.returncode == 0, proc.stderr
    from star_ros.evaluation.k_rules import DEFAULT_RULE
    assert f"number of phases: rule '{DEFAULT_RULE}'" in proc.stdout
    assert '3 CV folds' in proc.stdout and 'BIC' in proc.stdout
    table = [ln.split() for ln in proc.stdout.splitlines() if ln.strip()[:1].isdigit()]
    assert [r[0] for r in table[:3]] == ['1', '2', '3']
    assert 'chosen K = 2' in proc.stdout
    # no labels: neutral names, the spec's names not attached, each phase described
    assert "the spec's phase_names are not attached" in proc.stderr
    assert 'phase_0: occupancy' in proc.stdout and 'of its range per step' in proc.stdout
    from star_ros.model import load_model
    m = load_model(out)
    assert m.n_phases == 2 and m.metadata_['phase_names'] == ['phase_0', 'phase_1']
    assert m.metadata_['phase_count_choice']['chosen'] == 2
    assert m.metadata_['phase_naming'] == 'neutral'


def test_labels_file_names_the_phases_and_evaluate_scores_them(unlabelled):
    d = unlabelled['dir']
    model = d / 'labelled.npz'
    proc = run('star_ros.nodes.trainer', unlabelled['bag'], '--task', unlabelled['spec'],
               '--phases', 3, '--labels-file', unlabelled['labels'], '--max-iter', 20,
               '--seed', 1, '--out', model)
    assert proc.returncode == 0, proc.stderr
    assert 'matched (nearest) to 240 of 240 steps' in proc.stderr
    assert 'confusion (rows: learned phases, columns: labels)' in proc.stdout
    from star_ros.model import load_model
    names = load_model(model).metadata_['phase_names']
    assert names[:2] == ['slow', 'fast'] and len(set(names)) == 3     # K=3: one name numbered
    js, png = d / 'eval.json', d / 'eval.png'
    proc = run('star_ros.nodes.evaluate', '--model', model, '--bags', unlabelled['bag'],
               '--labels-file', unlabelled['labels'], '--horizon', 4, '--json', js, '--png', png)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(js.read_text())
    seg = res['segmentation']
    assert seg['labelled_steps'] == 240
    assert seg['many_to_one']['strict'] > 0.95          # two phases may share 'fast'
    assert seg['one_to_one']['strict'] <= seg['many_to_one']['strict']
    pred = res['prediction']
    assert pred['horizon'] == [1, 2, 3, 4] and pred['n_forecasts'] == 6 * (40 - 4 + 1)
    assert all(m < h for m, h in zip(pred['rmse'], pred['rmse_hold']))
    assert png.stat().st_size > 1000 and 'many-to-one' in proc.stdout


def test_by_order_naming_warns_and_bad_inputs_are_one_line(unlabelled, tmp_path):
    d = unlabelled['dir']
    proc = run('star_ros.nodes.trainer', unlabelled['bag'], '--task', unlabelled['spec'],
               '--phases', 2, '--name-phases', 'by-order', '--max-iter', 10,
               '--out', tmp_path / 'o.npz', '--quiet')
    assert proc.returncode == 0 and 'attached by time order' in proc.stderr
    bad = tmp_path / 'bad.csv'
    bad.write_text('time,label\n1,0\n')
    proc = run('star_ros.nodes.trainer', unlabelled['bag'], '--task', unlabelled['spec'],
               '--phases', 2, '--labels-file', bad, '--out', tmp_path / 'x.npz', '--quiet')
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f'trainer: error: {bad}: line 1:')
    proc = run('star_ros.nodes.evaluate', '--model', d / 'missing.npz', '--bags', unlabelled['bag'])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1


def test_labels_file_formats_and_matching(tmp_path):
    js = tmp_path / 'l.json'
    js.write_text(json.dumps([{'stamp_ns': 300, 'phase': 'slide'}, {'stamp_ns': 100, 'phase': 0},
                              {'stamp_ns': 200, 'phase': 'free'}]))
    t = read_labels_file(js, ['free', 'stick'])
    assert t.stamps_ns.tolist() == [100, 200, 300] and t.values.tolist() == [0, 0, 2]
    assert t.names == ['free', 'stick', 'slide']
    steps = np.array([90, 160, 240, 330, 1000])
    assert labels_at_steps(t, steps, 'in-force').tolist() == [-1, 0, 0, 2, 2]
    # nearest within half the median step interval (here 45 ns)
    assert labels_at_steps(t, steps, 'nearest').tolist() == [0, 0, 0, 2, -1]
    cases = [('stamp_ns,phase\n1,-2\n', 'line 2: phase must be >= 0'),
             ('stamp_ns,phase\nx,1\n', 'line 2: stamp_ns must be an integer'),
             ('stamp_ns,phase\n5,1\n5,2\n', 'two labels'),
             ('stamp_ns,phase\n', 'no labels')]
    for text, msg in cases:
        p = tmp_path / 'c.csv'
        p.write_text(text)
        with pytest.raises(LabelsFileError, match=msg):
            read_labels_file(p)


def test_scores_one_to_one_many_to_one_and_unlabelled_steps():
    true = [np.array([0, 0, 0, 1, 1, 1, -1])]
    pred = [np.array([0, 2, 0, 1, 1, 2, 1])]      # phases 0 and 2 split label 0 / 1
    s = segmentation_scores(true, pred, 3, 2)
    assert s['labelled_steps'] == 6 and s['confusion'] == [[2, 0], [0, 2], [1, 1]]
    assert s['one_to_one']['strict'] == pytest.approx(4 / 6)
    assert s['many_to_one']['mapping'][:2] == [0, 1]
    assert s['many_to_one']['strict'] >= s['one_to_one']['strict']


def test_implausible_phases():
    from star_ros.model.describe import implausible_phases
    from star_ros.model.synthetic import make_params
    p = make_params(n=2, m=1, K=3, dynamics='b_only', rng=0)
    B = p.B.copy()
    B[2] *= 50.0
    import numpy as np
    rare = [np.r_[np.zeros(120, int), np.ones(79, int), [2]]]        # phase 2: 0.5 %, 1 step
    flagged = implausible_phases(p.replace(B=B), rare)
    assert [f['phase'] for f in flagged] == [2]
    assert any('occupancy' in r for r in flagged[0]['reasons'])
    assert any('gain' in r for r in flagged[0]['reasons'])
    even = [np.repeat([0, 1, 2], [60, 60, 80])]
    assert implausible_phases(p, even) == []


def test_phases_auto_passes_the_specs_dynamics_groups_to_every_fold(unlabelled, tmp_path):
    """The CV fits of --phases auto get the spec's state names and dynamics groups too (a
    group naming states must resolve in every candidate model, not only the final one)."""
    spec = dict(TINY_SPEC, model=dict(TINY_SPEC['model'], dynamics_groups=[
        {'name': 'x', 'states': ['x'], 'across_phases': 'switching'},
        {'name': 'y', 'states': ['y'], 'across_phases': 'shared'}]))
    path = tmp_path / 'grouped.yaml'
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    out = tmp_path / 'grouped.npz'
    proc = run('star_ros.nodes.trainer', unlabelled['bag'], '--task', path, '--phases', 'auto',
               '--phases-range', 1, 2, '--cv-folds', 3, '--max-iter', 10, '--out', out,
               '--quiet')
    assert proc.returncode == 0, proc.stderr
    from star_ros.model import load_model
    groups = load_model(out).dynamics_groups_for(2)
    assert [g.across for g in groups] == ['switching', 'shared']
