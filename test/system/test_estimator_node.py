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
OUTPUTS = 'phase,phase/change,predicted_state,diagnostics'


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


def posteriors(outs):
    """The posterior rows of `phase` (step 0 of each episode carries none)."""
    return np.array([m['posterior'] for m in outs['phase'] if m['step'] > 0])


def last_diag(outs):
    assert outs['diagnostics'], 'no diagnostics received'
    d = outs['diagnostics'][-1]['status'][0]
    assert len(d['keys']) == len(set(d['keys'])), d['keys']      # no duplicate keys
    return d


def test_bag_replay_equals_offline_filter(trained_model, recorded_bags, tmp_path):
    """The key equivalence: a recorded bag replayed through the running node gives the
    posteriors of the offline filter on the trainer's trajectories of the same bag."""
    from star_ros.model import load_model
    assert trained_model['proc'].returncode == 0, trained_model['proc'].stderr
    model = load_model(trained_model['path'])
    bag = recorded_bags['mcap'][0]
    episodes = trajectories_from_bag(bag, model.metadata_['task_spec'])
    ref = offline_rows(model, episodes)
    n_steps = sum(len(e.states) for e in episodes)
    env = ros_env(tmp_path)
    # reliable inputs with a deep queue: on this shared 2-core machine a descheduled node
    # could otherwise drop input under load (best effort, or a full KEEP_LAST history), and
    # this test is about equality, not loss
    est = start_estimator(env, f'model_file:={trained_model["path"]}', 'diagnostics_period:=1.0',
                          'input_reliability:=reliable', 'input_qos_depth:=2000')
    try:
        outs = feed(tmp_path, env, [bag], expect=n_steps)
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert alive and rc == 0, err
    phase = outs['phase']
    want = np.concatenate([e.stamps for e in episodes])
    missing = sorted(set(want.tolist()) - {m['stamp'] for m in phase})
    assert len(phase) == n_steps, (len(phase), n_steps, missing, last_diag(outs), err)
    got = posteriors(outs)
    assert got.shape == ref.shape, (got.shape, ref.shape, err)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    # every step is stamped with the header stamp of its trigger; step 0 has no posterior
    np.testing.assert_array_equal([m['stamp'] for m in phase], want)
    assert [(m['episode'], m['step']) for m in phase] == [
        (i + 1, k) for i, e in enumerate(episodes) for k in range(len(e.states))]
    assert all(m['posterior'] == [] and m['most_likely'] == -1 for m in phase if m['step'] == 0)
    assert [m['most_likely'] for m in phase if m['step'] > 0] == list(ref.argmax(1))
    assert all(m['phase_names'] == ['slow', 'fast'] and m['frame_id'] == 'tiny' for m in phase)
    assert all(abs(sum(m['prior']) - 1) < 1e-9 and math.isfinite(m['log_likelihood'])
               for m in phase)
    # phase/change: the first transition of every episode, then each change of the argmax
    changes, k = [], 0
    for e in episodes:
        ml = ref[k:k + len(e.actions)].argmax(1)
        k += len(e.actions)
        prev = -1
        for i, cur in enumerate(ml):
            if cur != prev:
                changes.append((prev, int(cur), i + 1))
                prev = cur
    assert [(c['previous'], c['current'], c['step']) for c in outs['phase/change']] == changes
    assert outs['phase/change'][0]['previous_name'] == ''
    assert outs['phase/change'][0]['current_name'] in ('slow', 'fast')
    pred = outs['predicted_state']
    assert len(pred) == n_steps and pred[0]['state_names'] == ['x', 'y']
    assert len(pred[0]['mean']) == 2 and len(pred[0]['covariance']) == 4
    assert [m['stamp'] for m in pred] == [m['stamp'] for m in phase]
    d = last_diag(outs)
    v = d['values']
    assert d['name'] == '/estimator: phase estimation' and d['hardware_id'] == ''
    assert outs['diagnostics'][-1]['stamp'] > 0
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
    # stamps come from headers: no /clock needed
    est = start_estimator(env, f'model_file:={trained_model["path"]}', 'diagnostics_period:=0.3',
                          'use_sim_time:=true', 'input_reliability:=reliable',
                          'input_qos_depth:=2000')
    try:
        outs = feed(tmp_path, env, [bag], expect=sum(len(e.states) for e in episodes))
        wait_for(lambda: False, timeout=0.4)
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert alive and rc == 0, err
    got = posteriors(outs)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    for m in outs['predicted_state']:
        assert all(math.isfinite(x) for x in m['mean'] + m['covariance'])
    for m in outs['phase']:
        assert all(math.isfinite(x) for x in m['posterior'] + m['prior'])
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
        # issue 8: a directory, a zero period, phase names of the wrong length
        'directory': ([f'model_file:={tmp_path}'], f'model file {tmp_path}: is a directory'),
        'period0': ([f'model_file:={trained_model["path"]}', 'diagnostics_period:=0.0'],
                    'parameter diagnostics_period: must be > 0, not 0.0'),
        'names': ([f'model_file:={trained_model["path"]}', 'phase_names:=[a,b,c]'],
                  'parameter phase_names: 3 names (a, b, c) for a model of 2 phases'),
    }
    procs = {k: start_estimator(env, *v[0]) for k, v in cases.items()}
    # a message package missing at start-up: a star_ros_interfaces without messages shadows it
    shadow = tmp_path / 'shadow' / 'star_ros_interfaces'
    shadow.mkdir(parents=True)
    (shadow / '__init__.py').write_text('')
    env_missing = dict(env, PYTHONPATH=f'{shadow.parent}:{env["PYTHONPATH"]}')
    procs['nopkg'] = start_estimator(env_missing, f'model_file:={trained_model["path"]}')
    cases['nopkg'] = (None, 'message package star_ros_interfaces is not installed')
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
    import sys, json, rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import Trigger
    rclpy.init()
    n = Node('setter')
    out = []
    def call(cli, req):
        assert cli.wait_for_service(timeout_sec=10)
        f = cli.call_async(req)
        rclpy.spin_until_future_complete(n, f, timeout_sec=10)
        return f.result()
    sp = n.create_client(SetParameters, '/estimator/set_parameters')
    for name, value in json.loads(sys.argv[1]):     # one set_parameters call each
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        r = call(sp, req).results[0]
        out.append([name, r.successful, r.reason])
    r = call(n.create_client(Trigger, '/estimator/reset'), Trigger.Request())
    out.append(['reset', r.success, r.message])
    print(json.dumps(out))
''')


def set_parameters(env, changes):
    p = subprocess.run([PY, '-c', SETTER, json.dumps(changes)], env=env, capture_output=True,
                       text=True, timeout=40)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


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
        res = set_parameters(env, [['model_file', str(tmp_path / 'none.npz')],
                                   ['model_file', str(tmp_path)],
                                   ['model_file', str(other)],
                                   ['phase_names', ['p', 'q', 'r']],     # K is 2: refused
                                   ['phase_names', ['push', 'slide']]])
        outs = feed(tmp_path, env, [tiny_data['bag']], outputs='phase,phase/change,diagnostics')
        alive = est.poll() is None
    finally:
        rc, _, err = stop(est)
    assert alive and rc == 0, err
    missing, directory, reload, wrong, names, reset = res
    assert missing[1] is False and 'none.npz: no such file' in missing[2]
    assert directory[1] is False and f'{tmp_path}: is a directory' in directory[2]
    assert reload[1:] == [True, '']
    assert wrong[1] is False
    assert wrong[2] == 'parameter phase_names: 3 names (p, q, r) for a model of 2 phases'
    assert names[1:] == [True, '']
    assert reset[1] is True
    assert outs['phase'][0]['phase_names'] == ['push', 'slide']       # the names set last
    assert {c['current_name'] for c in outs['phase/change']} <= {'push', 'slide'}
    v = last_diag(outs)['values']
    assert v['reloads'] == '2' and v['model_file'] == str(other)
    assert v['phase_names'] == 'push,slide'


def test_config_files_match_the_parameter_tables():
    from star_ros.nodes import estimator, recorder
    from star_ros.nodes.runtime import render_markdown, render_yaml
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


def test_help_without_ros(tmp_path):
    """--help answers without rclpy.init (which would create the ROS log directory)."""
    import os
    log = tmp_path / 'never'
    p = subprocess.run([PY, '-m', 'star_ros.nodes.estimator', '--help'], capture_output=True,
                       text=True, timeout=30, env=dict(os.environ, ROS_LOG_DIR=str(log)))
    assert not log.exists()
    assert p.returncode == 0 and 'model_file' in p.stdout and 'phase/change' in p.stdout
    assert 'star_ros_interfaces/PhaseEstimate' in p.stdout


@pytest.mark.filterwarnings('ignore::DeprecationWarning')   # lark, imported by rclpy
def test_packed_outputs_are_what_rclpy_serializes(tiny_model):
    """The per-step writes into pre-serialized CDR give rclpy's own messages back."""
    from rclpy.serialization import deserialize_message
    from star_ros_interfaces.msg import PhaseEstimate, StatePrediction
    from star_ros.model import filter_init, filter_step, load_model
    from star_ros.nodes.estimator.outputs import EstimateOutputs

    class Pub:
        def __init__(self):
            self.sent = []

        def publish(self, m):
            self.sent.append(m)

    params = load_model(tiny_model).params_
    pubs = Pub(), Pub(), Pub()
    out = EstimateOutputs(*pubs, ['slow', 'fast'], ['x', 'y'], 'tiny', covariance=True)
    assert out.packed                                  # the fast path, not the fallback
    fs, rng = filter_init(params), np.random.default_rng(1)
    for k in range(4):
        res = filter_step(params, fs, rng.normal(size=2), rng.normal(size=1))
        fs = res.state
        ml = -1 if res.phase_posterior is None else int(res.phase_posterior.argmax())
        stamp = 1_234_000_000_567 + k
        out.publish_estimate(stamp, res, ml, 3, k)
        out.publish_prediction(stamp, res.predicted_mean, res.predicted_cov, 3, k)
        m = deserialize_message(pubs[0].sent[-1], PhaseEstimate)
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1234, 567 + k)
        assert m.header.frame_id == 'tiny' and list(m.phase_names) == ['slow', 'fast']
        assert list(m.posterior) == ([] if k == 0 else res.phase_posterior.tolist())
        assert list(m.prior) == res.phase_prior.tolist() and m.most_likely == ml
        assert m.switch_probability == res.switch_probability
        assert m.log_likelihood == res.log_likelihood and (m.episode, m.step) == (3, k)
        p = deserialize_message(pubs[1].sent[-1], StatePrediction)
        assert list(p.mean) == res.predicted_mean.tolist()
        assert list(p.covariance) == res.predicted_cov.ravel().tolist()
        assert list(p.state_names) == ['x', 'y'] and (p.episode, p.step) == (3, k)
    assert all(isinstance(b, bytes) for b in pubs[0].sent + pubs[1].sent)
    # exactly the CDR bytes, as an independent (strict) reader sees them: rosbags
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    ts = get_typestore(Stores.ROS2_JAZZY)
    for name in ('PhaseEstimate', 'StatePrediction'):
        text = (REPO / 'interfaces' / 'star_ros_interfaces' / 'msg' / f'{name}.msg').read_text()
        ts.register(get_types_from_msg(text, f'star_ros_interfaces/msg/{name}'))
    first = ts.deserialize_cdr(pubs[0].sent[0], 'star_ros_interfaces/msg/PhaseEstimate')
    assert first.posterior.size == 0 and first.most_likely == -1
    assert first.header.frame_id == 'tiny'
    for raw in pubs[0].sent[1:]:
        ts.deserialize_cdr(raw, 'star_ros_interfaces/msg/PhaseEstimate')
    for raw in pubs[1].sent:
        ts.deserialize_cdr(raw, 'star_ros_interfaces/msg/StatePrediction')
    no_cov = EstimateOutputs(*pubs, ['slow', 'fast'], ['x', 'y'], 'tiny', covariance=False)
    no_cov.publish_prediction(5, res.predicted_mean, None, 1, 1)
    assert list(deserialize_message(pubs[1].sent[-1], StatePrediction).covariance) == []
