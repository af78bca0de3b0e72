"""examples/panda_push: the spec a user wrote for a robot the project did not write loads,
its model options make a model, and (with panda-gym installed) its recorder's bags read back
through the assembler with the labels file matched to every step."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from star_ros.model import StarModel
from star_ros.taskspec import load_task_spec

EXAMPLE = Path(__file__).resolve().parents[2] / 'examples' / 'panda_push'


def test_the_example_spec_loads_and_its_groups_resolve():
    spec = load_task_spec(EXAMPLE / 'panda_push.yaml')
    assert spec.state_names[:3] == ['ee_x', 'ee_y', 'ee_z'] and spec.action_names == ['vx', 'vy', 'vz']
    m = spec.model
    model = StarModel(n_phases=2, dynamics=m['dynamics'], features=spec.feature_spec(),
                      dynamics_groups=m['dynamics_groups'], state_names=spec.state_names,
                      action_names=spec.action_names)
    groups = model.dynamics_groups_for(len(spec.state_names))
    assert [g.across for g in groups] == ['shared', 'switching']


def test_the_example_recorder_writes_bags_the_assembler_reads(tmp_path):
    pytest.importorskip('panda_gym', reason='panda-gym is not installed (the example needs it)')
    from star_ros.assembler import trajectories_from_bags
    from star_ros.evaluation.labels_file import labels_at_steps, read_labels_file
    spec_ = importlib.util.spec_from_file_location('panda_record', EXAMPLE / 'record.py')
    rec = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(rec)
    rec.record(tmp_path, 2, seed=0)
    spec = load_task_spec(EXAMPLE / 'panda_push.yaml')
    eps = trajectories_from_bags(sorted(tmp_path.glob('panda_push_*')), spec)
    labels = read_labels_file(tmp_path / 'labels.csv')
    assert len(eps) == 2
    assert sum(e.actions.shape[0] for e in eps) == len(labels.stamps_ns)
    for e in eps:       # every step has its label, by the stamp of its command
        T = e.actions.shape[0]
        assert (labels_at_steps(labels, np.asarray(e.stamps)[:T]) >= 0).all()
    S = np.concatenate([e.states for e in eps])
    assert np.isfinite(S).all() and np.ptp(S[:, spec.state_names.index('cube_x')]) > 0.02
