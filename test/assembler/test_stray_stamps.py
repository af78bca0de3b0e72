"""Issue 8 rows of the assembler: stray stamps (far past, far future, negative) among good
messages, a second publisher with a stale clock, restarts only when the trigger jumps, and
missed steps detected from stamp gaps."""
import copy

import numpy as np
import pytest

from ros_helpers import TINY_SPEC, Factory, tiny_episode, tiny_stream
from star_ros.assembler import Assembler, assemble_messages

S = 1_000_000_000
DT = S // 10

# TINY_SPEC plus a second sensor topic (the marker), so that a stray sensor stamp is not on
# the only sensor topic
SPEC = copy.deepcopy(TINY_SPEC)
SPEC['topics']['marker_pose'] = {'type': 'geometry_msgs/msg/PoseStamped'}
SPEC['state'].append({'name': 'box_x', 'topic': 'marker_pose', 'field': 'position.x'})


def clean_stream(eps, f, with_marker=True):
    """TINY stream plus marker_pose (box_x = 10 * x) before each command."""
    out = []
    for topic, ns, msg in tiny_stream(eps, f):
        if topic == 'command' and with_marker:
            out.append(('marker_pose', ns, f.pose(ns, x=10 * msg.position[0])))
        out.append((topic, ns, msg))
    return out


@pytest.fixture(scope='module')
def eps():
    rng = np.random.default_rng(11)
    return [tiny_episode(rng, T=30) for _ in range(2)]


def run(msgs, spec=SPEC):
    asm = Assembler(spec)
    steps = [s for m in msgs for s in asm.push(*m)] + asm.flush()
    return steps, asm


def same_steps(a, b):
    assert [s.stamp_ns for s in a] == [s.stamp_ns for s in b]
    assert [s.new_episode for s in a] == [s.new_episode for s in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.state, y.state)
        np.testing.assert_array_equal(x.action, y.action)


def insert_after(msgs, i, extra):
    return msgs[:i + 1] + extra + msgs[i + 1:]


@pytest.mark.parametrize('kind', ['ns', 'rosbags', 'rclpy'])
@pytest.mark.parametrize('topic', ['marker_pose', 'command'])
def test_stray_stamps_are_counted_and_do_not_restart(eps, topic, kind):
    f = Factory(kind)
    msgs = clean_stream(eps, f)
    ref, _ = run(msgs)
    # three strays among good messages in the first episode: far past, far future, negative
    at = [i for i, m in enumerate(msgs) if m[0] == 'command'][5:20:5]
    t_good = msgs[at[0]][1]
    stamps = [t_good - 100 * S + 1, t_good + 100 * S, -5 * S]   # Time.sec is an int32

    def stray(ns):
        if topic == 'command':
            return ('command', ns, f.joints(ns, ['u'], [0.7]))
        return ('marker_pose', ns, f.pose(ns, x=99.0))
    msgs2 = msgs
    for i, st in sorted(zip(at, stamps), reverse=True):
        msgs2 = insert_after(msgs2, i, [stray(st)])
    got, asm = run(msgs2)
    same_steps(got, ref)
    assert asm.resets == 0
    assert asm.skipped_by_topic[(topic, 'stamp_jump')] == 3, dict(asm.skipped_by_topic)
    assert asm.stats()['skipped_by_topic'][f'{topic}:stamp_jump'] == 3
    assert any(topic in h and 'another clock' in h for h in asm.hints())
    assert asm.missed_steps == 0


def test_second_publisher_with_a_stale_clock(eps):
    """Every marker_pose comes twice: from the tracker and from a node whose clock is 40 s
    behind; every step is still built (issue 8: 49/50 posteriors, not 1/50)."""
    f = Factory('ns')
    msgs = clean_stream(eps, f)
    ref, _ = run(msgs)
    stale = []
    n_stale = 0
    for topic, ns, msg in msgs:
        stale.append((topic, ns, msg))
        if topic == 'marker_pose':
            stale.append(('marker_pose', ns, f.pose(ns - 40 * S, x=-1.0)))
            n_stale += 1
    got, asm = run(stale)
    same_steps(got, ref)
    assert asm.resets == 0 and asm.skipped == {'stamp_jump': n_stale}
    assert asm.hints() and 'marker_pose' in asm.hints()[0]


def test_restart_needs_the_trigger_to_jump(eps):
    f = Factory('ns')
    msgs = clean_stream(eps[:1], f)
    # a bag played twice: every topic jumps back, the trigger too: a restart, nothing lost
    got, asm = run(msgs + msgs)
    assert asm.resets == 1 and not asm.skipped
    assert [s.new_episode for s in got].count(True) == 2 and len(got) == 2 * 31
    # only the sensors jump back (a publisher restarted its clock): no restart, counted
    later = [(t, ns, f.pose(ns - 100 * S, x=m.pose.position.x))
             if t in ('hand_pose', 'marker_pose') else (t, ns, m)
             for t, ns, m in clean_stream(eps[:1], f, with_marker=True)]
    got, asm = run(msgs[:30] + [m for m in later if m[1] > msgs[29][1]])
    assert asm.resets == 0
    assert asm.skipped_by_topic[('hand_pose', 'stamp_jump')] > 0
    assert asm.skipped_by_topic[('marker_pose', 'stamp_jump')] > 0


@pytest.mark.parametrize('trigger_first', [False, True])
def test_a_new_episode_in_either_arrival_order(eps, trigger_first):
    """The new episode's stamps jump forward on every topic: accepted as soon as the trigger
    and another topic agree, whichever comes first."""
    f = Factory('ns')
    msgs = clean_stream(eps, f)
    if trigger_first:
        out = []
        for m in msgs:
            if m[0] == 'command' and out and out[-1][1] == m[1] and out[-2][1] == m[1]:
                out[-2:] = [m, *out[-2:]]
            else:
                out.append(m)
        msgs = out
    episodes, asm = assemble_messages(msgs, SPEC)
    assert [e.T for e in episodes] == [30, 30] and not asm.skipped and asm.resets == 0
    for e, (_, _, lab) in zip(episodes, eps):
        np.testing.assert_array_equal(e.labels, lab)


def test_missed_steps_from_trigger_gaps(eps):
    f = Factory('ns')
    msgs = clean_stream(eps[:1], f, with_marker=False)
    cmd_stamps = [ns for t, ns, _ in msgs if t == 'command']
    lost = {cmd_stamps[10], cmd_stamps[20], cmd_stamps[21]}     # lost before the node
    msgs = [m for m in msgs if not (m[0] in ('command', 'hand_pose') and m[1] in lost)]
    episodes, asm = assemble_messages(msgs, TINY_SPEC)
    assert asm.missed_steps == 3
    assert [e.T for e in episodes] == [9, 8, 8]     # never a transition across a missed step
    np.testing.assert_array_equal(episodes[2].labels, eps[0][2][22:30])   # indices kept
    assert any('3 steps missed' in h and '0.1 s step' in h for h in asm.hints())


def test_missed_steps_in_bursts_of_every_other_message():
    """What a loaded 1 kHz soak shows: for a while every other message is lost.  The running
    median must not learn the lossy rate (it did, and then counted 81 % of the losses)."""
    f = Factory('ns')
    ms, msgs, lost = S // 1000, [], 0
    for k in range(3000):
        if (1000 <= k < 1500 or 2000 <= k < 2600) and k % 2:
            lost += 1                        # lost before the node
            continue
        t = S + k * ms
        msgs.append(('command', t, f.joints(t, ['u'], [0.1])))
    spec = copy.deepcopy(TINY_SPEC)
    spec['topics'] = {'command': spec['topics']['command']}
    spec['state'] = [{'name': 'u_state', 'topic': 'command', 'field': 'position', 'joint': 'u'}]
    spec['features'] = ['bias']
    spec['step']['episode_gap'] = 0.5
    steps, asm = run(msgs, spec)
    assert lost == 550 and len(steps) == 3000 - lost
    assert asm.missed_steps == lost


def test_no_missed_steps_on_jitter():
    f = Factory('ns')
    rng = np.random.default_rng(2)
    t, msgs = S, []
    for k in range(200):
        t += int(DT * rng.uniform(0.75, 1.25))       # +-25 % jitter of the trigger stamps
        msgs += [('hand_pose', t, f.pose(t, x=k)), ('command', t, f.joints(t, ['u'], [0.1]))]
    steps, asm = run(msgs, TINY_SPEC)
    assert asm.missed_steps == 0 and len(steps) == 200 and not steps[1:][0].new_episode


def test_missed_steps_in_period_mode():
    spec = copy.deepcopy(TINY_SPEC)
    spec['step'] = {'period': 0.1, 'tolerance': 0.02, 'episode_gap': 1.0}
    f = Factory('ns')
    msgs = []
    for k in range(20):
        if k in (7, 8, 9):                   # nothing at all for three periods
            continue
        t = S + k * DT
        msgs += [('hand_pose', t, f.pose(t, x=k)), ('command', t, f.joints(t, ['u'], [k]))]
    steps, asm = run(msgs, spec)
    assert asm.missed_steps == 3
    assert asm.dropped_steps == {'no_match:hand_pose': 3}
    assert [s.stamp_ns for s in steps if s.new_episode] == [S, S + 10 * DT]
