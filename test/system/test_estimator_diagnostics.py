"""Diagnostics that follow the state (pure: DiagnosticsState, assembler_counts), and the
estimator process on SIGHUP and on missed steps (real processes, real DDS)."""
import signal
from collections import Counter
from types import SimpleNamespace

import pytest

from ros_helpers import PY, TINY_TYPES, Factory, ros_env, start, stop, tiny_episode, \
    tiny_stream, wait_for, write_bag
from star_ros.nodes.estimator.diagnostics import ERROR, OK, WARN, DiagnosticsState, assembler_counts


def run(state, t, steps, errors=0, skipped=0, missed=0, non_finite=0, period=1.0):
    return state.update(t, period, steps, errors, skipped, missed, non_finite,
                        last_error='boom', hint='no message on command yet')


def test_levels_follow_the_last_period():
    s = DiagnosticsState(0.0)
    level, msg, _ = run(s, 1.0, 0)
    assert (level, msg) == (WARN, 'no model step yet (no message on command yet)')
    assert run(s, 2.0, 50)[:2] == (OK, '50.0 steps/s')
    level, msg, _ = run(s, 3.0, 100, errors=1)
    assert level == ERROR and msg == '1 filter errors in the last period: boom'
    assert run(s, 4.0, 150, errors=1)[0] == OK                # cleared with its cause
    level, msg, _ = run(s, 5.0, 200, errors=1, missed=3, skipped=2)
    assert level == WARN and msg == ('3 steps missed in the last period (gaps in the trigger '
                                     'stamps); 2 messages/steps skipped in the last period')
    assert run(s, 6.0, 250, errors=1, missed=3, skipped=2)[0] == OK
    assert run(s, 7.0, 260, errors=1, missed=3, skipped=2, non_finite=1)[:2] == (
        WARN, '1 non-finite outputs withheld in the last period')


def test_warn_when_steps_stop_flowing():
    s = DiagnosticsState(0.0)
    run(s, 1.0, 10)
    # one or two quiet periods are normal (an episode gap, a slow step rate): still OK
    assert run(s, 2.0, 10)[:2] == (OK, '0.0 steps/s')
    assert run(s, 3.0, 10)[0] == OK
    level, msg, rate = run(s, 4.0, 10)
    assert level == WARN and msg.startswith('no model step for 3.0 s') and rate == 0
    assert run(s, 5.0, 11)[0] == OK                            # flowing again


def test_assembler_counts_with_and_without_missed_steps():
    plain = SimpleNamespace(skipped=Counter(non_finite=2),
                            skipped_by_topic=Counter({('hand_pose', 'non_finite'): 2}),
                            dropped_steps=Counter({'no_match:hand_pose': 1}))
    kv = assembler_counts(plain)
    assert kv == {'skipped_non_finite': 2, 'skipped_non_finite:hand_pose': 2,
                  'dropped_step_no_match:hand_pose': 1, 'skipped_total': 3, 'missed_steps': 0}
    newer = SimpleNamespace(skipped=Counter(stamp_jump=1),
                            skipped_by_topic=Counter({('marker_pose', 'stamp_jump'): 1}),
                            dropped_steps=Counter(), missed_steps=4)
    kv = assembler_counts(newer)
    assert kv['skipped_stamp_jump:marker_pose'] == 1 and kv['missed_steps'] == 4


@pytest.mark.dds
@pytest.mark.parametrize('sig', [signal.SIGHUP, signal.SIGTERM])
def test_sighup_stops_like_sigterm(tiny_model, tmp_path, sig):
    """The terminal closed: the shared run loop drains, closes and exits 0, as on SIGTERM
    (the default SIGHUP action would kill the process: status -1)."""
    env = ros_env(tmp_path)
    proc = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args',
                  '-p', f'model_file:={tiny_model}'], env)
    log = tmp_path / 'roshome' / 'log'
    try:
        # up: its start-up line is in the ROS log
        assert wait_for(lambda: any('K=2' in f.read_text() for f in log.glob('*.log')),
                        timeout=30), proc.stderr
    finally:
        rc, _, err = stop(proc, sig=sig)
    assert rc == 0, (sig, rc, err)
    assert 'Traceback' not in err


@pytest.mark.dds
@pytest.mark.slow
def test_missed_steps_are_counted_and_warned(tiny_model, tmp_path):
    from star_ros.assembler import Assembler
    from star_ros.taskspec import load_task_spec
    from ros_helpers import TINY_SPEC
    if not hasattr(Assembler(load_task_spec(TINY_SPEC)), 'missed_steps'):
        pytest.skip('this Assembler does not detect missed steps yet (Assembler.missed_steps '
                    'comes with the assembler branch)')
    import numpy as np
    from test_estimator_node import feed, last_diag
    rng = np.random.default_rng(5)
    stream = list(tiny_stream([tiny_episode(rng, T=40)], Factory('rosbags'), labels=False))
    # two steps (their hand_pose and command) never arrive: a 0.3 s gap < episode_gap 0.5 s
    lost = {stream[2 * k][1] for k in (20, 21)}
    bag = write_bag(tmp_path / 'gap', [m for m in stream if m[1] not in lost],
                    {t: TINY_TYPES[t] for t in ('hand_pose', 'command')})
    env = ros_env(tmp_path)
    est = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
                 f'model_file:={tiny_model}', '-p', 'diagnostics_period:=0.2',
                 '-p', 'input_reliability:=reliable', '-p', 'input_qos_depth:=2000'], env)
    try:
        outs = feed(tmp_path, env, [bag], outputs='phase,diagnostics', rate=10.0)
    finally:
        rc, _, err = stop(est)
    assert rc == 0, err
    assert last_diag(outs)['values']['missed_steps'] == '2'
    statuses = [d['status'][0] for d in outs['diagnostics']]
    assert any(st['level'] == 1 and '2 steps missed in the last period' in st['message']
               for st in statuses), [st['message'] for st in statuses]
