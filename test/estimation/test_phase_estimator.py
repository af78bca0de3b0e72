"""The estimator's per-step logic without DDS: episodes against losses, restarts, the
non-finite guard, phase changes, predictions; the status built from it (clock mismatches,
a namesake in the graph)."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ros_helpers import TINY_SPEC, Factory, tiny_stream
from star_ros.assembler import Assembler, assemble_messages
from star_ros.estimation import (ERROR, OK, WARN, DiagnosticsState, PhaseEstimator, clock_kind,
                                 clock_problem, duplicate_problem)
from star_ros.estimation.node_status import NodeView, estimator_status

S = 1_000_000_000
DT = S // 10


class Outputs:
    """What the node's publishers would send, as tuples."""

    covariance = True

    def __init__(self):
        self.estimates, self.changes, self.predictions = [], [], []

    def publish_estimate(self, stamp, res, ml, ep, k, prior, posterior=None):
        self.estimates.append((stamp, ep, k, ml, posterior))

    def publish_change(self, stamp, prev, cur, prob, ep, k):
        self.changes.append((stamp, prev, cur, ep, k))

    def publish_prediction(self, stamp, mean, cov, ep, k):
        self.predictions.append((stamp, ep, k))


@pytest.fixture(scope='module')
def model(tiny_model):
    from star_ros.model import load_model
    return load_model(tiny_model)


def estimate(model, msgs):
    asm = Assembler(TINY_SPEC)
    est = PhaseEstimator(model.online_filter(), Outputs())
    for m in msgs:
        for step in asm.push(*m):
            est.step(step)
    for step in asm.flush():
        est.step(step)
    return est, asm


def test_a_lost_stretch_restarts_the_filter_within_the_episode(model, tiny_data):
    """Six commands lost (0.7 s > episode_gap): one episode, one counted restart; the
    posteriors are the offline filter's on the two segments."""
    (s, a, _), = tiny_data['episodes'][:1]
    msgs = list(tiny_stream([(s, a, None)], Factory('ns'), labels=False))
    cmd = [ns for t, ns, _ in msgs if t == 'command']
    lost = set(cmd[10:16])
    msgs = [m for m in msgs if not (m[0] == 'command' and m[1] in lost)]
    est, asm = estimate(model, msgs)
    assert est.counters['episodes'] == 1 and est.counters['restarts_after_loss'] == 1
    assert asm.missed_steps == 6 and asm.loss_gaps == 1
    out = est.outputs.estimates
    assert len(out) == len(s) - 6 and {e[1] for e in out} == {1}
    assert [e[2] for e in out] == list(range(10)) + list(range(len(s) - 16))
    episodes, _ = assemble_messages(msgs, TINY_SPEC)
    ref = np.concatenate([model.filter((e.states, e.actions)) for e in episodes])
    got = np.array([e[4] for e in out if e[4] is not None])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)
    # a change is reported at the first transition of each segment and at each switch
    assert est.outputs.changes[0][1] == -1 and est.outputs.changes[0][4] == 1
    assert sum(1 for c in est.outputs.changes if c[1] == -1) == 2


def test_two_episodes_count_two(model, tiny_data):
    eps = tiny_data['episodes'][:2]
    est, _ = estimate(model, list(tiny_stream(eps, Factory('ns'), labels=False)))
    assert est.counters['episodes'] == 2 and est.counters['restarts_after_loss'] == 0
    assert est.steps == sum(len(e[0]) for e in eps)


class BadFilter:
    """An online filter whose k-th update returns NaN (or raises)."""

    def __init__(self, online, bad_at, kind):
        self.online, self.bad_at, self.kind, self.n = online, bad_at, kind, 0

    def initial_state(self):
        return self.online.initial_state()

    def update(self, fs, s, a):
        self.n += 1
        res = self.online.update(fs, s, a)
        if self.n == self.bad_at:
            if self.kind == 'raise':
                raise ValueError('state has 3 values, the model 2')
            res = SimpleNamespace(**{k: getattr(res, k) for k in (
                'phase_posterior', 'phase_prior', 'switch_probability', 'state',
                'predicted_mean', 'predicted_cov')}, log_likelihood=float('nan'))
        return res


@pytest.mark.parametrize('kind', ['nan', 'raise'])
def test_non_finite_and_errors_are_withheld_counted_and_restart(model, tiny_data, kind):
    (s, a, _), = tiny_data['episodes'][:1]
    msgs = list(tiny_stream([(s, a, None)], Factory('ns'), labels=False))
    asm = Assembler(TINY_SPEC)
    est = PhaseEstimator(BadFilter(model.online_filter(), 8, kind), Outputs())
    est.want_prediction = True
    for m in msgs:
        for step in asm.push(*m):
            est.step(step)
    key = 'non_finite_outputs' if kind == 'nan' else 'filter_errors'
    assert est.counters[key] == 1 and est.steps == len(s) - 1
    assert est.counters['episodes'] == 1          # a restart, not an episode
    for _, _, k, _, post in est.outputs.estimates:
        assert post is None or all(math.isfinite(x) for x in post)
    ks = [e[2] for e in est.outputs.estimates]
    assert ks[:7] == list(range(7)) and ks[7] == 0      # the filter started again
    if kind == 'raise':
        assert 'ValueError: state has 3 values' in est.last_error


def test_reset_starts_a_new_episode(model, tiny_data):
    (s, a, _), = tiny_data['episodes'][:1]
    msgs = list(tiny_stream([(s, a, None)], Factory('ns'), labels=False))
    asm = Assembler(TINY_SPEC)
    est = PhaseEstimator(model.online_filter(), Outputs())
    for i, m in enumerate(msgs):
        if i == 20:
            asm.reset()
            est.reset()
        for step in asm.push(*m):
            est.step(step)
    assert est.counters['episodes'] == 2 and est.counters['restarts_after_loss'] == 0


@pytest.mark.parametrize('stamp, now, sim, words', [
    (23 * S, 1_797_000_000 * S, False, 'use_sim_time:=true likely needed'),
    (1_797_000_000 * S, 23 * S, True, 'use_sim_time:=false likely needed'),
    (23 * S, 0, True, 'no /clock has been received'),
    (23 * S, 24 * S, True, ''),
    (1_797_000_000 * S, 1_797_000_000 * S + 5_000_000, False, ''),
    (1_797_000_000 * S, 1_797_010_000 * S, False, 's from the node clock'),
])
def test_clock_mismatches_in_words(stamp, now, sim, words):
    got = clock_problem(stamp, now, sim)
    assert (words in got) if words else got == ''
    assert clock_kind(stamp) == ('wall' if stamp > 10 ** 18 else 'sim')


def test_a_namesake_in_the_graph_is_named():
    names = [('estimator', '/'), ('recorder', '/'), ('estimator', '/left'), ('estimator', '/')]
    pubs = [('estimator', '/', 'aa01'), ('estimator', '/', 'bb02'), ('x', '/', 'cc')]
    text = duplicate_problem(names, 'estimator', '/', pubs)
    assert text.startswith('2 nodes are named /estimator') and 'aa01, bb02' in text
    assert duplicate_problem(names, 'estimator', '/left') == ''
    assert duplicate_problem(names[:3], 'estimator', '/') == ''


def _status(est, asm, **view):
    return estimator_status(est, asm, DiagnosticsState(0.0), 1.0, 1.0,
                            NodeView('/estimator: phase estimation', **view), [])


def test_the_status_names_clocks_duplicates_and_losses(model, tiny_data):
    (s, a, _), = tiny_data['episodes'][:1]
    msgs = list(tiny_stream([(s, a, None)], Factory('ns'), labels=False))
    est, asm = estimate(model, msgs)
    now_wall = 1_797_000_000 * S
    st = _status(est, asm, clock_ns=est.last_stamp + 5_000_000)
    assert st.level == OK and st.values['stamp_age_ms_last'] == '5.00'
    st = _status(est, asm, clock_ns=now_wall)                 # sim stamps, wall clock
    assert st.level == WARN and 'use_sim_time:=true likely needed' in st.message
    assert 'use_sim_time' in st.values['clock']
    st = _status(est, asm, clock_ns=est.last_stamp, duplicate='2 nodes are named /estimator')
    assert st.level == ERROR and st.message.startswith('2 nodes are named')
    lost = [m for m in msgs if not (m[0] == 'command' and S + 10 * S // 10 <= m[1] < S + 16 * S // 10)]
    est, asm = estimate(model, lost)
    st = _status(est, asm, clock_ns=est.last_stamp)
    assert st.level == WARN and 'restarted from the prior 1 time' in st.message
    assert st.values['restarts_after_loss'] == 1 and st.values['missed_steps'] == 6
    assert st.values['loss_gaps'] == 1 and st.values['episodes'] == 1


def test_diagnostics_state_reports_jumps_back_once():
    d = DiagnosticsState(0.0)
    level, msg, _ = d.update(1.0, 1.0, 10, 0, 0, 0, 0, jumps_back=1)
    assert level == WARN and 'went back 1 time' in msg
    level, msg, _ = d.update(2.0, 1.0, 20, 0, 0, 0, 0, jumps_back=1)
    assert level == OK


def test_the_estimation_package_imports_no_ros():
    import subprocess
    import sys
    code = ('import sys, star_ros.estimation, star_ros.estimation.node_status; '
            'bad = [m for m in sys.modules if m.split(".")[0] in ("rclpy", "diagnostic_msgs")]; '
            'assert not bad, bad')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr


def test_the_controller_status_from_the_same_builder():
    from collections import Counter
    from star_ros.estimation.node_status import controller_status
    asm = SimpleNamespace(skipped=Counter({'non_finite': 2}), dropped_steps=Counter())
    c = dict.fromkeys(('steps', 'planned', 'held_no_goal', 'episodes', 'goals', 'bad_goals',
                       'filter_errors', 'non_finite_actions', 'internal_errors'), 0)
    view = NodeView('controller: phase-aware MPC', 'push.npz', info={'model_file': 'push.npz'})
    st = controller_status(c, asm, view, goal_set=False, goal_topic='goal')
    assert (st.level, st.message) == (WARN, 'no goal yet (on goal)')
    assert st.values['skipped_non_finite'] == 2 and st.hardware_id == 'push.npz'
    c.update(steps=5, planned=5)
    st = controller_status(c, asm, view, goal_set=True, goal_topic='goal', step_ms=[10, 20, 30])
    assert (st.level, st.message) == (OK, '5 steps planned') and st.values['step_ms_p50'] == '20.0'
    c['filter_errors'] = 1
    st = controller_status(c, asm, NodeView('c', last_error='ValueError: x'), goal_set=True,
                           goal_topic='goal')
    assert (st.level, st.message) == (ERROR, 'errors: ValueError: x')


def test_a_clock_stepping_back_builds_no_transition_across_it(model, tiny_data):
    """Stamps step back 0.3 s (< episode_gap) after step 15: the filter restarts at the first
    step after the hidden ones, and every posterior is the offline filter's on the segments
    (before the fix one posterior spanned the jump with a log-likelihood of -45,247)."""
    (s, a, _), = tiny_data['episodes'][:1]
    f = Factory('ns')
    msgs = list(tiny_stream([(s, a, None)], f, labels=False))
    cut, shift = 2 * 16, 3 * DT
    later = [(t, ns - shift, f.pose(ns - shift, x=m.pose.position.x, y=m.pose.position.y)
              if t == 'hand_pose' else f.joints(ns - shift, ['u'], list(m.position)))
             for t, ns, m in msgs[cut:]]
    stream = msgs[:cut] + later
    est, asm = estimate(model, stream)
    assert asm.jumps_back == 1 and est.counters['episodes'] == 1
    assert est.counters['restarts_after_loss'] == 1
    episodes, _ = assemble_messages(stream, TINY_SPEC)
    assert len(episodes) == 2
    ref = np.concatenate([model.filter((e.states, e.actions)) for e in episodes])
    got = np.array([e[4] for e in est.outputs.estimates if e[4] is not None])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)
    lls = np.array(est.log_likelihoods)
    assert lls.min() > -1e3, lls.min()
