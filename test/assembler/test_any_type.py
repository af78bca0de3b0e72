"""Any installed message type in a task spec: fields by their `ros2 topic echo --field` path,
checked against the definition at load time; header-less types with `stamp: arrival`; a
robot's own message type end to end through a bag; frames; episode markers."""
import copy
from types import SimpleNamespace as NS

import numpy as np
import pytest

from ros_helpers import write_bag
from star_ros.assembler import Assembler, assemble_messages, load_bag
from star_ros.assembler.readers import frame_of
from star_ros.taskspec import TaskSpecError, load_task_spec

S, DT = 1_000_000_000, 100_000_000
VENDOR = 'vendor_msgs/msg/ArmState'
VENDOR_MSG = 'std_msgs/Header header\nfloat64[3] q\ngeometry_msgs/Wrench wrench_ext\n' \
             'float32[] temperatures\nstring mode\n'


@pytest.fixture(scope='module')
def vendor_type(tmp_path_factory):
    """A robot's own message type, registered as an installed .msg file would be."""
    from star_ros.bags import register_msg_files
    path = tmp_path_factory.mktemp('vendor') / 'ArmState.msg'
    path.write_text(VENDOR_MSG)
    assert register_msg_files({VENDOR: path}, names=[VENDOR]) == []
    return VENDOR


def spec(**over):
    d = {
        'task': 'anytype', 'version': 1,
        'step': {'trigger': 'cmd', 'tolerance': 0.02, 'episode_gap': 0.5},
        'topics': {'cmd': {'type': 'geometry_msgs/msg/Twist', 'stamp': 'arrival'},
                   'arm': {'type': VENDOR}},
        'state': [{'name': 'q1', 'topic': 'arm', 'field': 'q[1]'},
                  {'name': 'fx', 'topic': 'arm', 'field': 'wrench_ext.force.x'},
                  {'name': 't0', 'topic': 'arm', 'field': 'temperatures[0]'}],
        'action': [{'name': 'vx', 'topic': 'cmd', 'field': 'linear.x'}],
        'features': ['bias'],
    }
    for k, v in over.items():
        d[k] = v
    return d


def arm_ns(t, q1=0.0, fx=0.0, temps=(20.0,), frame='base'):
    stamp = NS(sec=t // S, nanosec=t % S)
    return NS(header=NS(stamp=stamp, frame_id=frame), q=[0.0, q1, 0.0],
              wrench_ext=NS(force=NS(x=fx, y=0.0, z=0.0), torque=NS(x=0.0, y=0.0, z=0.0)),
              temperatures=list(temps), mode='run')


def twist_ns(vx):
    z = NS(x=0.0, y=0.0, z=0.0)
    return NS(linear=NS(x=vx, y=0.0, z=0.0), angular=z)


def stream(n=6, t0=S, frame='base', temps=(20.0,)):
    for k in range(n):
        t = t0 + k * DT
        yield 'arm', t, arm_ns(t, q1=0.1 * k, fx=-k, temps=temps, frame=frame)
        yield 'cmd', t + 1_000_000, twist_ns(0.5 * k)     # arrival: 1 ms after the arm state


def test_twist_and_a_vendor_message_are_read(vendor_type):
    steps = []
    asm = Assembler(spec())
    for m in stream():
        steps += asm.push(*m)
    steps += asm.flush()
    assert len(steps) == 6 and not asm.skipped
    np.testing.assert_allclose([s.state for s in steps], [[0.1 * k, -k, 20.0] for k in range(6)])
    np.testing.assert_allclose([s.action[0] for s in steps], [0.5 * k for k in range(6)])


def test_a_vendor_message_through_a_bag(vendor_type, tmp_path):
    from star_ros.bags import typestore
    T = typestore().types

    def real(topic, t, m):
        if topic == 'cmd':
            v = T['geometry_msgs/msg/Vector3']
            return T['geometry_msgs/msg/Twist'](linear=v(x=m.linear.x, y=0.0, z=0.0),
                                                angular=v(x=0.0, y=0.0, z=0.0))
        h = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=t // S, nanosec=t % S), frame_id='base')
        v = T['geometry_msgs/msg/Vector3']
        w = T['geometry_msgs/msg/Wrench'](force=v(x=m.wrench_ext.force.x, y=0.0, z=0.0),
                                          torque=v(x=0.0, y=0.0, z=0.0))
        return T[VENDOR](header=h, q=np.array(m.q), wrench_ext=w,
                         temperatures=np.array(m.temperatures, dtype=np.float32), mode='run')
    bag = write_bag(tmp_path / 'bag', ((t, s, real(t, s, m)) for t, s, m in stream()),
                    {'cmd': 'geometry_msgs/msg/Twist', 'arm': VENDOR})
    res = load_bag(bag, spec())
    (ep,) = res.episodes
    np.testing.assert_allclose(ep.states[:, :2], [[0.1 * k, -k] for k in range(6)])
    np.testing.assert_allclose(ep.actions[:, 0], [0.5 * k for k in range(5)])


@pytest.mark.parametrize('field, message', [
    ('q', r"state\[0\].field: 'q' is not a field of vendor_msgs/msg/ArmState "
          r"\(vendor_msgs/msg/ArmState.q is an array: name one element, e.g. q\[0\]\)"),
    ('q[3]', r'ArmState.q has 3 elements, not 4'),
    ('wrench_ext.forse.x', r"ArmState.wrench_ext has no field 'forse' \(fields: force, torque\)"),
    ('wrench_ext.force', r'is a geometry_msgs/msg/Vector3, not a number: name one of its fields'),
    ('mode', r'ArmState.mode is a string, not a number'),
    ('q[0].x', r'ArmState.q is a float64: it has no field'),
])
def test_field_paths_are_checked_at_load_time(vendor_type, field, message):
    d = spec()
    d['state'][0]['field'] = field
    with pytest.raises(TaskSpecError, match=message) as exc:
        load_task_spec(d, source='arm.yaml')
    assert str(exc.value).startswith('arm.yaml: state[0].field: ')
    assert '\n' not in str(exc.value)


def test_header_less_and_unknown_types_need_the_right_keys(vendor_type):
    d = spec()
    del d['topics']['cmd']['stamp']
    with pytest.raises(TaskSpecError, match='topics.cmd.stamp: geometry_msgs/msg/Twist has no '
                                            'header: set `stamp: arrival`'):
        load_task_spec(d)
    d = spec()
    d['topics']['arm']['type'] = 'vendor_msgs/msg/Unknown'
    with pytest.raises(TaskSpecError, match='topics.arm.type: vendor_msgs/msg/Unknown is not an '
                                            'installed message type'):
        load_task_spec(d)


def test_an_element_beyond_a_sequence_is_counted(vendor_type):
    asm = Assembler(spec())
    for m in stream(temps=()):
        asm.push(*m)
    asm.flush()
    assert asm.skipped['wrong_size'] == 6 and 'temperatures has 0 values' in \
        asm.last_detail['wrong_size']


@pytest.mark.parametrize('mode', ['warn', 'skip'])
def test_frames_are_checked_counted_and_optionally_refused(vendor_type, mode):
    d = spec()
    d['topics']['arm'].update(frame='world', frame_mismatch=mode)
    asm = Assembler(d)
    steps = []
    for m in list(stream(n=3, frame='world')) + list(stream(n=3, t0=S + 3 * DT, frame='camera')):
        steps += asm.push(*m)
    steps += asm.flush()
    st = asm.stats()
    assert st['frame_mismatches'] == {'arm': 3}
    hint = [h for h in asm.hints() if 'frame' in h]
    assert hint and "3 message(s) on arm in frame 'camera', expected 'world'" in hint[0]
    if mode == 'warn':
        assert len(steps) == 6 and 'frame_mismatch' not in asm.skipped
    else:
        assert len(steps) == 3 and asm.skipped['frame_mismatch'] == 3
        assert st['dropped_steps'] == {'no_match:arm': 3}


def test_frame_of_serialized_messages_matches_the_object():
    from star_ros.bags import typestore
    T = typestore().types
    h = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=1, nanosec=2),
                                 frame_id='tool0')
    msg = T['sensor_msgs/msg/JointState'](header=h, name=['a'], position=np.array([1.0]),
                                          velocity=np.array([]), effort=np.array([]))
    raw = bytes(typestore().serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
    assert frame_of(raw) == frame_of(msg) == 'tool0'
    assert frame_of(twist_ns(0.0)) is None


def test_output_frame_rules(vendor_type):
    d = spec(output_frame='map')
    assert load_task_spec(d).output_frame == 'map'
    d = spec()
    d['topics']['cmd'] = {'type': 'geometry_msgs/msg/TwistStamped', 'frame': 'base'}
    assert load_task_spec(d).output_frame == 'base'          # the trigger's declared frame
    assert load_task_spec(spec()).output_frame is None         # the trigger messages' own
    d = spec()
    d['topics']['cmd']['frame'] = 'base'                       # stamped on arrival: no header
    with pytest.raises(TaskSpecError, match='topics.cmd.frame: a topic stamped on arrival'):
        load_task_spec(d)


def test_episode_marker_splits_a_continuous_recording(vendor_type):
    d = spec()
    d['step']['episode_marker'] = {'topic': 'reset', 'type': 'std_msgs/msg/Empty'}
    s = load_task_spec(d)
    assert s.all_topics()['reset'] == 'std_msgs/msg/Empty'
    msgs = list(stream(n=4)) + [('reset', S + 4 * DT - 1, NS())] + list(stream(n=4, t0=S + 4 * DT))
    episodes, asm = assemble_messages(msgs, s, source='rec')
    assert [e.T for e in episodes] == [3, 3] and asm.stats()['episode_markers'] == 1
    assert [e.source for e in episodes] == ['rec#0', 'rec#1']
    # without the marker the same stream is one episode (no gap in the stamps)
    plain = copy.deepcopy(d)
    del plain['step']['episode_marker']
    episodes, _ = assemble_messages([m for m in msgs if m[0] != 'reset'], plain)
    assert [e.T for e in episodes] == [7]


def test_the_trigger_frame_is_kept_for_the_outputs(vendor_type):
    d = spec()
    d['step']['trigger'] = 'arm'
    asm = Assembler(d)
    for m in stream(n=3, frame='tool0'):
        asm.push(*m)
    assert asm.trigger_frame == 'tool0'          # the estimator's outputs use it by default
    asm = Assembler(spec())
    for m in stream(n=3):
        asm.push(*m)
    assert asm.trigger_frame is None             # a header-less trigger has none
