"""Task specs from hostile or careless hands: a seeded mutation corpus of the shipped specs
is refused in one line naming the key (or accepted and harmless), never a traceback; the
YAML bounds of ``star_ros.taskspec.safe_yaml``; the ROS topic name rules against rclpy's own."""
import json
import random
import subprocess

import pytest

from ros_helpers import PY, ros_env
from spec_fuzz import CLASS_NAMES, mutations, shipped_specs
from star_ros.assembler.core import Assembler
from star_ros.control.spec import ControlSpecError, load_control_spec
from star_ros.taskspec.ros_names import MAX_LENGTH, relative_topic_problem
from star_ros.taskspec.safe_yaml import MAX_BYTES, YamlLimitError, load_yaml_file, load_yaml_text
from star_ros.taskspec import TaskSpecError, load_task_spec

SEED, PER_SPEC = 17, 60


def _outcome(path):
    """'accepted' or the one-line refusal; anything else raises (the test fails)."""
    try:
        spec = load_task_spec(path)
    except TaskSpecError as exc:
        return str(exc)
    # what the trainer and the estimator do next with an accepted spec
    spec.feature_spec()
    Assembler(spec)
    assert len(json.dumps(spec.to_dict())) < MAX_BYTES     # the model file's metadata
    if spec.raw.get('control') is not None:
        try:
            load_control_spec(spec)
        except ControlSpecError as exc:
            assert '\n' not in str(exc)
    return 'accepted'


def test_the_mutation_corpus_is_refused_in_one_line_or_accepted(tmp_path):
    counts = {'cases': 0, 'refused': 0, 'accepted': 0}
    for name, data, key in mutations(SEED, PER_SPEC):
        path = tmp_path / 'spec.yaml'
        path.write_bytes(data)
        outcome = _outcome(path)
        counts['cases'] += 1
        if outcome == 'accepted':
            counts['accepted'] += 1
            assert name.split(':')[1] not in CLASS_NAMES, f'{name}: accepted'
            continue
        counts['refused'] += 1
        assert '\n' not in outcome and outcome.startswith(f'{path}: '), (name, outcome)
        if key is not None:
            assert key in outcome, (name, outcome)
    print(f'spec fuzz (seed {SEED}): {counts}')
    n_specs = len(shipped_specs())
    assert counts['cases'] == n_specs * (PER_SPEC + len(CLASS_NAMES))
    assert counts['refused'] > counts['accepted'] > 0      # the mutations bite, some are benign


def test_the_corpus_is_the_same_for_the_same_seed():
    a = [(n, d) for n, d, _ in mutations(3, 5)]
    assert a == [(n, d) for n, d, _ in mutations(3, 5)]
    assert a != [(n, d) for n, d, _ in mutations(4, 5)]


@pytest.mark.parametrize('text,expect', [
    ('a: ' + '[' * 20000 + ']' * 20000, 'a: line 1: nested deeper than 32 levels'),
    ('model: {l0: &l0 [x, x, x, x, x, x, x, x, x, x], '
     + ', '.join(f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 10) + ']' for i in range(1, 7))
     + '}', 'nodes through aliases (an alias bomb?)'),
    ('control: &c {x: *c}', 'control.x: an alias refers to a node that contains it'),
    ('a: 1\nb: 2\na: 3\n', "line 3: key 'a' given twice"),
    ('x0: &x0 [1]\n' + ''.join(f'x{i}: &x{i} [*x{i - 1}]\n' for i in range(1, 100)),
     'nested deeper than 32 levels through aliases'),
    ('a: !!python/object/apply:os.system [echo]', 'not valid YAML'),
    ('a: "\x02"', 'not valid YAML'),
])
def test_yaml_bounds(text, expect):
    with pytest.raises(YamlLimitError) as err:
        load_yaml_text(text, 'f.yaml')
    assert str(err.value).startswith('f.yaml: ') and expect in str(err.value)
    assert '\n' not in str(err.value)


def test_yaml_file_bounds(tmp_path):
    big = tmp_path / 'big.yaml'
    big.write_bytes(b'a: 1\n' + b'#' * MAX_BYTES)
    with pytest.raises(YamlLimitError, match=f'larger than {MAX_BYTES} bytes'):
        load_yaml_file(big)
    latin = tmp_path / 'latin.yaml'
    latin.write_bytes(b'a: 1\n# caf\xe9\n')
    with pytest.raises(YamlLimitError, match=r'line 2: byte 0xe9 is not UTF-8'):
        load_yaml_file(latin)
    shared = tmp_path / 'shared.yaml'            # aliases that do not explode are fine
    shared.write_text('a: &a [1, 2]\nb: *a\n')
    assert load_yaml_file(shared) == {'a': [1, 2], 'b': [1, 2]}


def _names(rng: random.Random, n: int) -> list[str]:
    alphabet = 'ab_Z09/ .-~{}é'
    out = ['a', 'a/b', 'a__b', '_a', 'a_', '1a', 'a/1b', 'a//b', 'a/', '/a', '~/a', '', 'x' * 201,
           'x' * 200, 'hand pose', 'händ', '{node}/a', 'a-b', 'a.b']
    for _ in range(n):
        out.append(''.join(rng.choice(alphabet) for _ in range(rng.randint(1, 8))))
    return out


def test_topic_name_rules_agree_with_rclpy():
    """A name the spec accepts is one rcl accepts (expanded under a namespace), and the
    other way round, on a seeded corpus."""
    pytest.importorskip('rclpy')
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_topic_name import validate_topic_name
    disagree = []
    assert 'characters (at most' in relative_topic_problem('x' * (MAX_LENGTH + 1))
    for name in _names(random.Random(5), 3000):
        if len(name) > MAX_LENGTH:      # ours is shorter on purpose: room for a namespace
            continue
        ours = relative_topic_problem(name) is None
        try:
            validate_topic_name(name)
            validate_full_topic_name('/ns/' + name)
            theirs = not name.startswith(('/', '~')) and '{' not in name
        except Exception:
            theirs = False
        if ours != theirs:
            disagree.append(name)
    assert not disagree, disagree[:10]


def _case(name):
    return next((d for n, d, _ in mutations(SEED, 0) if n == name))


TRAINER_CASES = ['push:latin1_comment', 'push:list_as_topic', 'push:alias_bomb_model',
                 'push:n_phases_1e18', 'push:nested_20000']
ESTIMATOR_CASES = ['push:period_1e-12', 'push:spaced_topic', 'push:self_alias_control',
                   'push:int_401_digits_tolerance']


def test_trainer_refuses_hostile_specs_in_one_line(tmp_path, tiny_data):
    for i, name in enumerate(TRAINER_CASES):
        spec = tmp_path / f'{i}.yaml'
        spec.write_bytes(_case(name))
        p = subprocess.run([PY, '-m', 'star_ros.nodes.trainer', str(tiny_data['bag']),
                            '--task', str(spec), '--out', str(tmp_path / 'm.npz')],
                           capture_output=True, text=True, timeout=60, env=ros_env(tmp_path))
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1, (name, p.stderr[-2000:])
        assert lines[0].startswith(f'trainer: error: {spec}: '), (name, lines)
        assert not (tmp_path / 'm.npz').exists()


def test_estimator_refuses_hostile_specs_in_one_line(tmp_path, tiny_model):
    procs = {}
    for i, name in enumerate(ESTIMATOR_CASES):
        spec = tmp_path / f'{i}.yaml'
        spec.write_bytes(_case(name))
        procs[name] = subprocess.Popen(
            [PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
             f'model_file:={tiny_model}', '-p', f'task_spec:={spec}', '-r', f'__node:=est{i}'],
            env=ros_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for name, p in procs.items():
        try:
            _, err = p.communicate(timeout=60)
        finally:
            p.kill()
        lines = [line for line in err.splitlines() if line.strip()]
        assert p.returncode == 2 and len(lines) == 1, (name, err[-2000:])
        assert lines[0].startswith('estimator: error: '), (name, lines)
