"""Losses are not episode starts: a lost stretch longer than episode_gap (the other topics
kept coming, the middleware reported losses, or episodes are marked) is counted and splits
the episode into segments; a clock stepping back a little never builds a transition across
the steps it hid, and is counted."""
import copy

import numpy as np
import pytest

from ros_helpers import TINY_SPEC, TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag
from star_ros.assembler import Assembler, assemble_messages, load_bag

S = 1_000_000_000
DT = S // 10


@pytest.fixture(scope='module')
def eps():
    rng = np.random.default_rng(5)
    return [tiny_episode(rng, T=30) for _ in range(2)]


def run(msgs, spec=TINY_SPEC, **kw):
    asm = Assembler(spec, **kw)
    steps = [s for m in msgs for s in asm.push(*m)] + asm.flush()
    return steps, asm


def drop_commands(msgs, first, n):
    """The stream without the commands of steps first .. first+n-1 of the first episode."""
    cmd = [ns for t, ns, _ in msgs if t == 'command']
    lost = set(cmd[first:first + n])
    return [m for m in msgs if not (m[0] == 'command' and m[1] in lost)]


def test_six_lost_commands_in_a_bag_are_a_counted_loss_not_an_episode(eps, tmp_path):
    """0.7 s without the trigger (episode_gap 0.5 s) while hand_pose kept coming."""
    f = Factory('rosbags')
    msgs = drop_commands(list(tiny_stream(eps[:1], f)), 10, 6)
    bag = write_bag(tmp_path / 'lossy', msgs, TINY_TYPES)
    res = load_bag(bag, TINY_SPEC)
    st = res.stats
    assert st['missed_steps'] == 6 and st['loss_gaps'] == 1 and st['steps'] == 25
    # one episode (#0) in two segments, never a transition across the lost steps
    assert [e.source.rsplit('#', 1)[1] for e in res.episodes] == ['0', '0.1']
    assert [e.T for e in res.episodes] == [9, 14]
    # the steps after the loss keep their place in the episode: the labels still fit
    np.testing.assert_array_equal(res.episodes[1].labels, eps[0][2][16:30])
    assert any('taken as losses' in h for h in res.hints)


def test_a_real_episode_gap_still_opens_an_episode(eps):
    f = Factory('ns')
    steps, asm = run(list(tiny_stream(eps, f)))
    assert asm.episode == 1 and asm.loss_gaps == 0 and asm.missed_steps == 0
    assert [s.index for s in steps if s.new_episode] == [0, 0]


def test_a_loss_of_every_topic_reported_by_the_middleware_is_no_episode(eps):
    """Both topics lost for 0.8 s: only the middleware's message-lost event tells."""
    f = Factory('ns')
    msgs = list(tiny_stream(eps[:1], f))
    cmd = [ns for t, ns, _ in msgs if t == 'command']
    lost = set(cmd[12:20])
    asm = Assembler(TINY_SPEC)
    steps = []
    reported = False
    for m in msgs:
        if m[1] in lost:
            if not reported:
                asm.note_lost('hand_pose', 3)      # the event counts fewer than were lost
                reported = True
            continue
        steps += asm.push(*m)
    steps += asm.flush()
    assert asm.episode == 0 and asm.loss_gaps == 1 and asm.missed_steps == 8
    assert asm.lost_messages == {'hand_pose': 3}
    assert len(steps) == 31 - 8
    assert [s.index for s in steps if s.new_episode] == [0, 20]
    # without the event the same stream is two episodes (nothing tells a loss)
    _, plain = run([m for m in msgs if m[1] not in lost])
    assert plain.episode == 1 and plain.loss_gaps == 0


def test_episode_markers_open_episodes_and_make_gaps_losses(eps):
    f = Factory('ns')
    msgs = list(tiny_stream(eps, f))
    second = [ns for t, ns, _ in msgs if t == 'command'][31]     # first step of episode 1
    asm = Assembler(TINY_SPEC, episode_markers=True)
    steps = []
    for m in msgs:
        if m[1] == second and m[0] == 'hand_pose':
            asm.mark_episode(second)
        steps += asm.push(*m)
    steps += asm.flush()
    assert asm.episode == 1 and asm.loss_gaps == 0
    assert [(s.episode, s.index) for s in steps if s.new_episode] == [(0, 0), (1, 0)]
    # markers in use: the 2 s gap of the stream without the second marker is a loss
    steps, asm = run(msgs, episode_markers=True)
    assert asm.episode == 0 and asm.loss_gaps == 1 and asm.missed_steps == 20
    assert [(s.episode, s.index) for s in steps if s.new_episode] == [(0, 0), (0, 51)]


@pytest.mark.parametrize('back', [0.25, 0.45])
def test_a_clock_stepping_back_less_than_episode_gap_splits_and_is_counted(eps, back):
    """Wall-clock stamps step back by less than episode_gap in the middle of an episode:
    the messages stamped before the old last stamp are out of order, and the first step
    after them must not be joined to the last one before (a transition across hidden
    steps)."""
    f = Factory('ns')
    msgs = list(tiny_stream(eps[:1], f))
    cut = 2 * 15                                 # after step 14 (hand_pose, command pairs)
    shift = int(back * S)
    later = [(t, ns - shift, f.pose(ns - shift) if t == 'hand_pose'
              else f.joints(ns - shift, ['u'], [0.1])) for t, ns, _ in msgs[cut:] if t != 'true_phase']
    steps, asm = run([m for m in msgs[:cut] if m[0] != 'true_phase'] + later)
    assert asm.jumps_back == 1
    assert asm.skipped['out_of_order'] > 0
    starts = [s for s in steps if s.new_episode]
    assert len(starts) == 2 and starts[1].episode == 0      # a segment, not an episode
    before, after = steps[steps.index(starts[1]) - 1], starts[1]
    assert after.stamp_ns > before.stamp_ns
    assert any('went back 1 time' in h for h in asm.hints())


def test_a_clock_jumping_back_far_is_counted(eps):
    """A bag played again (stamps back by more than episode_gap): a restart, counted."""
    f = Factory('ns')
    msgs = list(tiny_stream(eps[:1], f))
    steps, asm = run(msgs + msgs)
    assert asm.resets == 1 and asm.jumps_back == 1
    assert len(steps) == 62


def test_single_topic_losses_are_counted_as_steps():
    """The soak's stream (one topic at 1 kHz): short bursts are missed steps, sent =
    steps + missed_steps."""
    spec = copy.deepcopy(TINY_SPEC)
    spec['topics'] = {'command': spec['topics']['command']}
    spec['state'] = [{'name': 'u_state', 'topic': 'command', 'field': 'position', 'joint': 'u'}]
    spec['features'] = ['bias']
    f = Factory('ns')
    rng = np.random.default_rng(3)
    lost = set(rng.choice(np.arange(10, 5000), size=400, replace=False).tolist())
    lost |= set(range(2000, 2040))
    msgs = [('command', S + k * 1_000_000, f.joints(S + k * 1_000_000, ['u'], [0.1]))
            for k in range(5000) if k not in lost]
    steps, asm = run(msgs, spec)
    assert len(steps) + asm.missed_steps == 5000 and asm.episode == 0
