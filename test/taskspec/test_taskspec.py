"""Task spec loading and validation (no rclpy)."""
import copy

import pytest
import yaml

from ros_helpers import REPO, TINY_SPEC
from star_ros.taskspec import TaskSpecError, load_task_spec


def test_push_and_mill_load():
    push = load_task_spec(REPO / 'config' / 'push.yaml')
    assert push.task == 'push' and push.trigger == 'command' and push.period is None
    assert push.state_names == ['hand_x', 'hand_y', 'desired_x', 'desired_y', 'box_x', 'box_y']
    assert push.action_names == ['push_dx', 'push_dy']
    assert push.tolerance == 0.02 and push.episode_gap == 0.5
    assert push.labels.topic == 'true_phase'
    assert push.phase_names == ['free', 'stiction', 'sliding']
    assert push.all_topics()['true_phase'] == 'std_msgs/msg/Int32'
    mill = load_task_spec(REPO / 'config' / 'mill.yaml')
    assert [c.unwrap for c in mill.state] == [True, False, False, False, True]
    raw = mill.to_dict()
    raw['projections']['eigengrasp'] = {}
    empty = load_task_spec(raw, source='mill.yaml')
    assert empty.empty_projections() == ['eigengrasp']
    with pytest.raises(TaskSpecError, match='mill.yaml: projections.eigengrasp: no weights'):
        empty.require_complete()
    filled = empty.with_projections({'eigengrasp': {'right_index_joint_1': 0.6,
                                                    'right_thumb_joint_1': 0.8}})
    filled.require_complete()
    assert filled.projections['eigengrasp']['right_thumb_joint_1'] == 0.8


def test_round_trip_through_dict_and_yaml(tmp_path):
    push = load_task_spec(REPO / 'config' / 'push.yaml')
    assert load_task_spec(push.to_dict(), source=push.source) == push
    p = tmp_path / 's.yaml'
    p.write_text(yaml.safe_dump(push.to_dict()))
    assert load_task_spec(p).state == push.state


def test_feature_spec_passthrough():
    fs = load_task_spec(REPO / 'config' / 'push.yaml').feature_spec()
    assert fs.dim == 4


def _bad(mutate):
    d = copy.deepcopy(TINY_SPEC)
    mutate(d)
    return d


@pytest.mark.parametrize('mutate, key', [
    (lambda d: d.pop('state'), 'state: missing'),
    (lambda d: d.update(extra=1), 'extra: unknown key'),
    (lambda d: d['step'].update(period=0.1), 'step: set exactly one'),
    (lambda d: d['step'].update(trigger='nope'), 'step.trigger'),
    (lambda d: d['step'].update(tolerance=-1), 'step.tolerance: must be >= 0'),
    (lambda d: d['step'].update(episode_gap='x'), 'step.episode_gap: must be a number'),
    (lambda d: d['topics'].update({'/abs': {'type': 'sensor_msgs/msg/JointState'}}), 'relative'),
    (lambda d: d['topics']['command'].update(type='std_msgs/msg/String'), 'topics.command.type'),
    (lambda d: d['state'][0].update(topic='nope'), r'state\[0\].topic'),
    (lambda d: d['state'][0].update(field='position.q'), r'state\[0\].field'),
    (lambda d: d['state'][1].update(name='x'), r'state\[1\].name: .x. is already used'),
    (lambda d: d['state'][0].update(unwrap=True), r'state\[0\].unwrap: only for angles'),
    (lambda d: d['action'][0].pop('joint'), r'action\[0\]: a sensor_msgs/msg/JointState channel'),
    (lambda d: d['action'][0].update(projection='p'), r'action\[0\]'),
    (lambda d: d['features'].append({'diff': ['x', 'zz']}), r'features\[2\]'),
    (lambda d: d['features'].append(7), r'features\[2\]'),
    (lambda d: d['labels'].update(type='std_msgs/msg/String'), 'labels.type'),
    (lambda d: d['model'].update(dynamics='weird'), 'model.dynamics'),
    (lambda d: d['model'].update(phase_names=['a']), 'model.phase_names'),
    (lambda d: d.update(version=2), 'version'),
])
def test_errors_name_the_key(mutate, key):
    with pytest.raises(TaskSpecError, match=key) as exc:
        load_task_spec(_bad(mutate), source='spec.yaml')
    assert str(exc.value).startswith('spec.yaml: ')


def test_errors_name_the_file(tmp_path):
    p = tmp_path / 'broken.yaml'
    p.write_text('task: [unclosed')
    with pytest.raises(TaskSpecError, match='broken.yaml: not valid YAML'):
        load_task_spec(p)
    with pytest.raises(TaskSpecError, match='nothere.yaml: cannot read'):
        load_task_spec(tmp_path / 'nothere.yaml')
    p.write_text('- a list\n')
    with pytest.raises(TaskSpecError, match='must be a YAML mapping'):
        load_task_spec(p)
    # safe_load only: python tags are rejected
    p.write_text('task: !!python/object/apply:os.system ["true"]\n')
    with pytest.raises(TaskSpecError, match='not valid YAML'):
        load_task_spec(p)


def test_shipped_specs_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_task_spec('push').task == 'push'
    assert load_task_spec('mill.yaml').task == 'mill'
    wrench = load_task_spec('push_wrench')
    assert wrench.topics['wrench'] == 'geometry_msgs/msg/WrenchStamped'
    assert wrench.setpoint_actions and wrench.action_names == ['push_dx', 'push_dy']
    with pytest.raises(TaskSpecError, match='nope.yaml: cannot read'):
        load_task_spec('nope.yaml')
