"""estimator node as a process over real DDS: equivalence with the offline filter, bad input,
start-up errors, runtime reload and reset, and the parameter table <-> config file."""
import json
import math
import subprocess
import textwrap

import numpy as np
import pytest

from ros_helpers import (PY, REPO, TINY_SPEC, TINY_TYPES, Factory, ros_env, start, stop,
                         wait_for, write_bag)
from star_ros.assembler import assemble_messages, trajectories_from_bag

pytestmark = [pytest.mark.dds, pytest.mark.slow]
OUTPUTS = 'phase,phase/stamped,phase/most_likely,predicted_state,predicted_state/covariance,diagnostics'


def start_estimator(env, *params, params_file=None):
    args = [PY, '-m', 'star_ros.nodes.estimator', '--ros-args']
    if params_file:
        args += ['--params-file', str(params_file)]
    for p in params:
        args += ['-p', p]
    return start(args, env)


def feed(tmp_path, env, bags, expect=0, outputs=OUTPUTS, rate=40.0, timeout=40):
    out = tmp_path / f'feed_{len(list(tmp_path.glob("feed_*")))}.json'
    args = [PY, str(REPO / 'test' / 'ros_tool.py'), '--out', str(out), '--outputs', outputs,
            '--rate', str(rate), '--expect', str(expect), '--quiet', '1.5', '--timeout', str(timeout)]
    for b in bags:
        args += ['--bag', str(b)]
    p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=timeout + 15)
    assert p.returncode == 0, p.stderr
    return json.loads(out.read_text())['outputs']


def offline_rows(model, episodes):
    return np.concatenate([np.asarray(model.filter((e.states, e.actions))) for e in episodes])


def last_diag(outs):
    assert outs['diagnostics'], 'no diagnostics received'
    return outs['diagnostics'][-1]['status'][0]


def test_bag_replay_equals_offline_filter(trained_model, recorded_bags, tmp_path):
    """The key equivalence: a recorded bag replayed through the running node gives the
    posteriors of the offline filter on the trainer's trajectories of the same bag."""
    from star_ros.model import load_model
    assert trained_model['proc'].returncode == 0, trained_model['proc'].stderr
    model = load_model(trained_model['path'])
    bag = recorded_bags['mcap'][0]
    episodes = trajectories_from_bag(bag, model.metadata_['task_spec'])
    ref = offline_rows(model, episodes)
    env = ros_env(tmp_path)
    # reliable inputs: on this shared 2-core machine a descheduled node could otherwise drop
    # best-effort input under load, and this test is about equality, not loss
    est = start_estimator(env, f'model_file:={trained_model["path"]}', 'diagnostics_period:=0.5',
                          'input_reliability:=reliable')
    try:
        outs = feed(tmp_path, env, [bag], expect=len(ref))
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert alive and rc == 0, err
    got = np.array([m['data'] for m in outs['phase']])
    assert got.shape == ref.shape, (got.shape, ref.shape, err)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert all(m['dims'] == [['phase', 2]] for m in outs['phase'])
    # stamps: the header stamp of step k+1 for posterior row k (step 0 has no posterior)
    stamps = np.concatenate([e.stamps[1:] for e in episodes])
    np.testing.assert_array_equal([m['stamp'] for m in outs['phase/stamped']], stamps)
    assert outs['phase/stamped'][0]['name'] == ['slow', 'fast']
    assert [m['data'] for m in outs['phase/most_likely']] == list(ref.argmax(1))
    n_steps = sum(len(e.states) for e in episodes)
    assert len(outs['predicted_state']) == n_steps
    cov = outs['predicted_state/covariance'][0]
    assert cov['dims'] == [['state', 2], ['state', 2]] and len(cov['data']) == 4
    d = last_diag(outs)
    v = d['values']
    assert int(v['steps']) == n_steps and int(v['episodes']) == len(episodes)
    assert v['skipped_total'] == '0' and d['level'] == 0, d
    assert math.isfinite(float(v['log_likelihood_mean'])) and 'latency_us_p99' in v


def _bad_bag(path):
    """A TINY bag with one bad message of each kind; returns (bag, the messages)."""
    f = Factory('rosbags')
    S = 1_000_000_000
    t = [3 * S + k * S // 10 for k in range(16)]
    msgs = []
    for k in range(16):
        x = 0.05 * k
        if k == 3:
            msgs.append(('hand_pose', t[k], f.pose(t[k], x=float('nan'))))
        else:
            msgs.append(('hand_pose', t[k], f.pose(t[k], x=x)))
        if k == 6:
            msgs.append(('command', t[k], f.joints(t[k], ['v'], [0.1])))               # missing joint
        elif k == 8:
            msgs.append(('command', t[k], f.joints(t[k], ['u'], [0.1, 0.2])))          # wrong size
        elif k == 10:
            msgs.append(('command', t[k], f.joints(t[k], ['u'], [float('inf')])))      # inf
        else:
            msgs.append(('command', t[k], f.joints(t[k], ['u'], [0.1])))
        if k == 12:
            msgs.append(('hand_pose', t[k] + 1, f.pose(t[k] - 1000, x=7.0)))          # out of order
    return write_bag(path, msgs, {'hand_pose': TINY_TYPES['hand_pose'],
                                  'command': TINY_TYPES['command']}), msgs


def test_bad_input_is_counted_and_skipped(trained_model, tmp_path):
    from star_ros.model import load_model
    model = load_model(trained_model['path'])
    bag, msgs = _bad_bag(tmp_path / 'bad')
    episodes, asm = assemble_messages(msgs, TINY_SPEC)
    ref = offline_rows(model, episodes)
    env = ros_env(tmp_path)
    est = start_estimator(env, f'model_file:={trained_model["path"]}', 'diagnostics_period:=0.3',
                          'use_sim_time:=true', 'input_reliability:=reliable')     # stamps come from headers: no /clock needed
    try:
        outs = feed(tmp_path, env, [bag], expect=len(ref))
        wait_for(lambda: False, timeout=0.4)
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert alive and rc == 0, err
    got = np.array([m['data'] for m in outs['phase']])
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    for m in outs['predicted_state'] + outs['predicted_state/covariance']:
        assert all(math.isfinite(x) for x in m['data'])
    v = last_diag(outs)['values']
    assert v['skipped_non_finite'] == '2'          # NaN pose, inf command
    assert v['skipped_missing_joint'] == '1' and v['skipped_missing_joint:command'] == '1'
    assert v['skipped_wrong_size'] == '1' and v['skipped_out_of_order'] == '1'
    assert v['dropped_step_bad_trigger:command'] == '3'
    assert v['dropped_step_no_match:hand_pose'] == '1'
    assert 'lacks joint(s) u' in v['hints']
    assert dict(asm.skipped) == {'non_finite': 2, 'missing_joint': 1, 'wrong_size': 1,
                                 'out_of_order': 1}


def test_startup_errors_are_one_line(tmp_path, trained_model):
    env = ros_env(tmp_path)
    garbage = tmp_path / 'garbage.npz'
    garbage.write_bytes(b'not a model at all')
    from star_ros.model import load_model, save_model
    m = load_model(trained_model['path'])
    nospec = tmp_path / 'nospec.npz'
    m.metadata_ = {}
    save_model(nospec, m, metadata={})
    wrongdim = tmp_path / 'spec3.yaml'
    import copy
    import yaml
    spec3 = copy.deepcopy(TINY_SPEC)
    spec3['state'].append({'name': 'z', 'topic': 'hand_pose', 'field': 'position.z'})
    wrongdim.write_text(yaml.safe_dump(spec3))
    cases = {
        'unset': ([], 'parameter model_file is not set'),
        'missing': (['model_file:=/nonexistent/model.npz'], 'no such file'),
        'garbage': ([f'model_file:={garbage}'], 'garbage.npz'),
        'nospec': ([f'model_file:={nospec}'], 'no task_spec in its metadata'),
        'dims': ([f'model_file:={trained_model["path"]}', f'task_spec:={wrongdim}'],
                 '2 state / 1 action dimensions but the task spec'),
        'badparam': ([f'model_file:={trained_model["path"]}', 'executor:=fancy'],
                     'executor'),
    }
    procs = {k: start_estimator(env, *v[0]) for k, v in cases.items()}
    for k, p in procs.items():
        try:
            out, err = p.communicate(timeout=15)
        finally:
            stop(p)
        lines = [l for l in err.splitlines() if l.strip()]
        assert p.returncode == 2, (k, err)
        assert len(lines) == 1 and lines[0].startswith('estimator: error: '), (k, err)
        assert cases[k][1] in lines[0], (k, lines[0])


SETTER = textwrap.dedent('''
    import sys, time, json, rclpy
    from rclpy.node import Node
    from rcl_interfaces.srv import SetParameters
    from rcl_interfaces.msg import Parameter, ParameterValue, ParameterType
    from std_srvs.srv import Trigger
    rclpy.init()
    n = Node('setter')
    out = {}
    def call(cli, req):
        assert cli.wait_for_service(timeout_sec=10)
        f = cli.call_async(req)
        rclpy.spin_until_future_complete(n, f, timeout_sec=10)
        return f.result()
    sp = n.create_client(SetParameters, '/estimator/set_parameters')
    for value in sys.argv[1:]:
        req = SetParameters.Request(parameters=[Parameter(name='model_file', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=value))])
        r = call(sp, req).results[0]
        out[value] = [r.successful, r.reason]
    r = call(n.create_client(Trigger, '/estimator/reset'), Trigger.Request())
    out['reset'] = [r.success, r.message]
    print(json.dumps(out))
''')


def test_runtime_reload_and_reset(trained_model, tiny_data, tmp_path):
    from star_ros.model import load_model, save_model
    m = load_model(trained_model['path'])
    other = tmp_path / 'other.npz'
    save_model(other, m, metadata={**m.metadata_, 'phase_names': ['a', 'b']})
    env = ros_env(tmp_path)
    est = start_estimator(env, f'model_file:={trained_model["path"]}', 'diagnostics_period:=0.2',
                          'executor:=single_threaded',
                          params_file=REPO / 'config' / 'estimator.yaml')
    try:
        p = subprocess.run([PY, '-c', SETTER, str(tmp_path / 'none.npz'), str(other)], env=env,
                           capture_output=True, text=True, timeout=40)
        assert p.returncode == 0, p.stderr
        res = json.loads(p.stdout.strip().splitlines()[-1])
        outs = feed(tmp_path, env, [tiny_data['bag']], outputs='phase/stamped,diagnostics')
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert alive and rc == 0, err
    assert res[str(tmp_path / 'none.npz')][0] is False
    assert 'no such file' in res[str(tmp_path / 'none.npz')][1]
    assert res[str(other)] == [True, '']
    assert res['reset'][0] is True
    assert outs['phase/stamped'][0]['name'] == ['a', 'b']       # the reloaded model's names
    v = last_diag(outs)['values']
    assert v['reloads'] == '1' and v['model_file'] == str(other)


def test_config_files_match_the_parameter_tables():
    from star_ros.nodes import estimator, recorder
    from star_ros.nodes._common import render_markdown, render_yaml
    for mod, name in ((estimator, 'estimator'), (recorder, 'recorder')):
        text = (REPO / 'config' / f'{name}.yaml').read_text()
        assert text == render_yaml(name, mod.PARAMS, f'Parameters of `ros2 run star_ros {name}` '
                                                     f'(README.md).'), \
            f'regenerate: python -m star_ros.nodes.{name} --write-config config/{name}.yaml'
        import yaml
        params = yaml.safe_load(text)['/**']['ros__parameters']
        assert list(params) == [p.name for p in mod.PARAMS]
        assert render_markdown(mod.PARAMS) in (REPO / 'README.md').read_text(), \
            f'README.md: paste `python -m star_ros.nodes.{name} --markdown`'
    from star_ros.nodes import sim
    assert render_markdown(sim.PARAMS) in (REPO / 'README.md').read_text(), \
        'README.md: paste `python -m star_ros.nodes.sim --markdown`'


def test_help_without_ros():
    p = subprocess.run([PY, '-m', 'star_ros.nodes.estimator', '--help'], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 0 and 'model_file' in p.stdout and 'phase/most_likely' in p.stdout


@pytest.mark.filterwarnings('ignore::DeprecationWarning')   # lark, imported by rclpy
def test_packed_outputs_are_what_rclpy_serializes():
    """The per-step splice into pre-serialized CDR gives rclpy's own message back."""
    import array
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    from star_ros.nodes.estimator import PackedOutput

    class Pub:
        topic_name = '/test'

        def __init__(self):
            self.sent = []

        def publish(self, m):
            self.sent.append(m)

    phase = Float64MultiArray()
    phase.layout.dim = [MultiArrayDimension(label='phase', size=3, stride=3)]
    stamped = JointState()
    stamped.name = ['free', 'stiction', 'sliding']
    values = np.array([0.25, 1e-300, 0.75])
    got = {}
    for msg, field, stamp in ((phase, 'data', False), (stamped, 'position', True)):
        out = PackedOutput(Pub(), msg, field, 3, stamped=stamp)
        assert out._pieces is not None               # the splice, not the fallback, is used
        out.publish(values.tobytes(), 1_234_000_000_567)
        got[field] = m = deserialize_message(out.pub.sent[-1], type(msg))
        assert getattr(m, field) == array.array('d', values.tolist())
        with pytest.raises(ValueError):
            out.publish(values[:2].tobytes())
    assert got['data'].layout == phase.layout
    assert list(got['position'].name) == stamped.name
    assert (got['position'].header.stamp.sec, got['position'].header.stamp.nanosec) == (1234, 567)
