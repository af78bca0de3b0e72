"""Assembler on the real sensor types (WrenchStamped, TwistStamped, Odometry, PointStamped,
Vector3Stamped, Float64MultiArray, Float64) and on actions from set-points, with duck-typed,
rosbags and rclpy messages; bag == live for set-point actions."""
import copy
import math
from types import SimpleNamespace

import numpy as np
import pytest

from ros_helpers import write_bag
from star_ros.assembler import Assembler, assemble_messages, load_bag
from star_ros.taskspec import TaskSpecError, load_task_spec

S = 1_000_000_000
DT = S // 10
ARRIVAL_DELAY = 3_000_000          # receive time of the header-less topics after the step stamp

TYPES = {
    'odom': 'nav_msgs/msg/Odometry',
    'wrench': 'geometry_msgs/msg/WrenchStamped',
    'twist': 'geometry_msgs/msg/TwistStamped',
    'point': 'geometry_msgs/msg/PointStamped',
    'vec': 'geometry_msgs/msg/Vector3Stamped',
    'gripper': 'std_msgs/msg/Float64',
    'forward': 'std_msgs/msg/Float64MultiArray',
    'equilibrium': 'geometry_msgs/msg/PoseStamped',
    'joint_command': 'sensor_msgs/msg/JointState',
}

SPEC = {
    'task': 'types', 'version': 1,
    'step': {'trigger': 'odom', 'tolerance': 0.02, 'episode_gap': 0.5},
    'topics': {t: {'type': ty} for t, ty in TYPES.items()},
    'state': [
        {'name': 'odom_x', 'topic': 'odom', 'field': 'position.x'},
        {'name': 'odom_yaw', 'topic': 'odom', 'field': 'yaw', 'unwrap': True},
        {'name': 'odom_vx', 'topic': 'odom', 'field': 'twist.twist.linear.x'},
        {'name': 'fz', 'topic': 'wrench', 'field': 'force.z'},
        {'name': 'ty', 'topic': 'wrench', 'field': 'wrench.torque.y'},
        {'name': 'wz', 'topic': 'twist', 'field': 'angular.z'},
        {'name': 'py', 'topic': 'point', 'field': 'y'},
        {'name': 'vz', 'topic': 'vec', 'field': 'vector.z'},
        {'name': 'grip', 'topic': 'gripper', 'field': 'data'},
    ],
    'action': [
        {'name': 'dx', 'topic': 'equilibrium', 'field': 'position.x', 'setpoint': True},
        {'name': 'dyaw', 'topic': 'equilibrium', 'field': 'yaw', 'setpoint': True},
        {'name': 'dq', 'topic': 'joint_command', 'field': 'position', 'joint': 'j2',
         'setpoint': True},
        {'name': 'fwd1', 'topic': 'forward', 'field': 'data', 'index': 1},
    ],
    'features': ['bias'],
}
SPEC['topics']['gripper']['stamp'] = 'arrival'
SPEC['topics']['forward']['stamp'] = 'arrival'


# -- messages, three ways ------------------------------------------------------------------

def _rclpy_class(msgtype):
    from star_ros.nodes.runtime import import_msg
    return import_msg(msgtype)


def _set(msg, path, value):
    *head, last = path.split('.')
    obj = msg
    for h in head:
        obj = getattr(obj, h)
    setattr(obj, last, value)


def _quat(yaw):
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def rclpy_message(msgtype, stamp_ns, values):
    msg = _rclpy_class(msgtype)()
    if hasattr(msg, 'header'):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), S)
    for path, v in values.items():
        _set(msg, path, v)
    return msg


def _to_ns(msg):
    """An rclpy message as nested SimpleNamespaces and lists (duck typing, nothing else)."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return SimpleNamespace(**{f: _to_ns(getattr(msg, f))
                                  for f in msg.get_fields_and_field_types()})
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ('array', 'ndarray'):
        return [_to_ns(v) for v in msg]
    return msg


def _to_rosbags(ts, msgtype, value):
    """An rclpy message as the rosbags typestore's dataclass (as read from a bag)."""
    from rosbags.typesys.store import Nodetype
    kwargs = {}
    for name, (node, detail) in ts.fielddefs[msgtype][1]:
        v = getattr(value, name)
        if node == Nodetype.NAME:
            kwargs[name] = _to_rosbags(ts, detail, v)
        elif node in (Nodetype.SEQUENCE, Nodetype.ARRAY):
            (inner, inner_detail), _ = detail
            if inner == Nodetype.NAME:
                kwargs[name] = [_to_rosbags(ts, inner_detail, x) for x in v]
            elif inner_detail[0] == 'string':
                kwargs[name] = list(v)
            else:
                kwargs[name] = np.asarray(v, dtype=inner_detail[0])
        else:
            kwargs[name] = v
    return ts.types[msgtype](**kwargs)


def make(kind, msgtype, stamp_ns, values):
    msg = rclpy_message(msgtype, stamp_ns, values)
    if kind == 'rclpy':
        return msg
    if kind == 'ns':
        return _to_ns(msg)
    from star_ros.bags import typestore
    return _to_rosbags(typestore(), msgtype, msg)


def truth(rng, T):
    """Per step k: the published values (dict per topic) and the expected state."""
    steps = []
    eq_x, eq_yaw, q2 = 0.3, 3.0, 0.1
    for k in range(T + 1):
        yaw = 2.8 + 0.2 * k                   # crosses +pi: unwrapped in the state
        v = dict(x=rng.normal(), vx=rng.normal(), fz=rng.normal(), ty=rng.normal(),
                 wz=rng.normal(), py=rng.normal(), vz=rng.normal(), grip=rng.normal(),
                 fwd=[rng.normal(), rng.normal(), rng.normal()],
                 eq_x=eq_x, eq_yaw=eq_yaw, q2=q2, yaw=yaw)
        steps.append(v)
        eq_x += rng.uniform(-0.02, 0.02)
        eq_yaw += 0.3                         # wraps through pi: the difference stays 0.3
        q2 += rng.uniform(-0.1, 0.1)
    states = np.array([[v['x'], v['yaw'], v['vx'], v['fz'], v['ty'], v['wz'], v['py'], v['vz'],
                        v['grip']] for v in steps])
    wrap = lambda a: math.atan2(math.sin(a), math.cos(a))
    actions = np.array([[b['eq_x'] - a['eq_x'], wrap(b['eq_yaw'] - a['eq_yaw']),
                         b['q2'] - a['q2'], a['fwd'][1]] for a, b in zip(steps, steps[1:])])
    return steps, states, actions


def stream(kind, steps, t0=S):
    """(topic, receive-or-log ns, msg) in a robot-like order: trigger (odom) last."""
    out = []
    for k, v in enumerate(steps):
        t = t0 + k * DT
        qx, qy, qz, qw = _quat(v['yaw'])
        ex, ey, ez, ew = _quat(v['eq_yaw'])
        out += [
            ('wrench', t, make(kind, TYPES['wrench'], t, {'wrench.force.z': v['fz'],
                                                          'wrench.torque.y': v['ty']})),
            ('twist', t, make(kind, TYPES['twist'], t, {'twist.angular.z': v['wz']})),
            ('point', t, make(kind, TYPES['point'], t, {'point.y': v['py']})),
            ('vec', t, make(kind, TYPES['vec'], t, {'vector.z': v['vz']})),
            ('gripper', t + ARRIVAL_DELAY, make(kind, TYPES['gripper'], 0, {'data': v['grip']})),
            ('forward', t + ARRIVAL_DELAY, make(kind, TYPES['forward'], 0, {'data': v['fwd']})),
            ('equilibrium', t, make(kind, TYPES['equilibrium'], t, {
                'pose.position.x': v['eq_x'], 'pose.orientation.z': ez,
                'pose.orientation.w': ew})),
            ('joint_command', t, make(kind, TYPES['joint_command'], t, {
                'name': ['j1', 'j2'], 'position': [0.0, v['q2']]})),
            ('odom', t, make(kind, TYPES['odom'], t, {
                'pose.pose.position.x': v['x'], 'pose.pose.orientation.z': qz,
                'pose.pose.orientation.w': qw, 'twist.twist.linear.x': v['vx']})),
        ]
    return out


@pytest.mark.parametrize('kind', ['ns', 'rosbags', 'rclpy'])
def test_every_type_and_setpoint_actions(kind):
    steps, states, actions = truth(np.random.default_rng(3), T=12)
    episodes, asm = assemble_messages(stream(kind, steps), SPEC)
    assert not asm.skipped and not asm.dropped_steps, (asm.skipped, asm.dropped_steps)
    assert len(episodes) == 1
    ep = episodes[0]
    np.testing.assert_allclose(ep.states[:, 1], states[:, 1], atol=1e-12)   # unwrapped yaw
    assert ep.states[:, 1].max() > math.pi
    np.testing.assert_allclose(ep.states, states, atol=1e-12)
    np.testing.assert_allclose(ep.actions, actions, atol=1e-12)
    np.testing.assert_allclose(ep.actions[:, 1], 0.3, atol=1e-12)           # wrapped difference


def test_setpoint_steps_live_come_one_step_late_and_equal_the_bag(tmp_path):
    """Live: step t leaves the assembler when step t+1's set-point is matched; the steps are
    those of the offline trajectory (also read back from a real bag)."""
    steps, states, actions = truth(np.random.default_rng(5), T=8)
    msgs = stream('rclpy', steps)
    asm = Assembler(SPEC)
    live = []
    for topic, ns, msg in msgs:
        out = asm.push(topic, ns, msg)
        if topic == 'odom' and ns > S:
            # the trigger of step k completes step k-1 (its action needed step k's set-point)
            assert [s.stamp_ns for s in out] == [ns - DT]
        else:
            assert out == []
        live += out
    assert [s.action_known for s in live] == [True] * 8
    tail = asm.expire(S + 8 * DT + int(0.4 * S))         # within the episode gap: still open
    assert tail == []
    tail = asm.expire(S + 8 * DT + int(0.6 * S))         # the episode is over: last step out
    assert len(tail) == 1 and not tail[0].action_known and np.all(tail[0].action[:3] == 0)
    live += tail
    np.testing.assert_allclose(np.stack([s.state for s in live]), states, atol=1e-12)
    np.testing.assert_allclose(np.stack([s.action for s in live[:-1]]), actions, atol=1e-12)
    # the same messages through a bag (rosbags on the reading side; log time = receive time)
    from star_ros.bags import typestore
    ts = typestore()
    bag_msgs = [(t, ns, _to_rosbags(ts, TYPES[t], m)) for t, ns, m in msgs]
    res = load_bag(write_bag(tmp_path / 'b', bag_msgs, TYPES, 'mcap'), SPEC)
    (ep,) = res.episodes
    np.testing.assert_array_equal(ep.states, np.stack([s.state for s in live]))
    np.testing.assert_array_equal(ep.actions, np.stack([s.action for s in live[:-1]]))


def test_a_missing_setpoint_ends_the_segment():
    steps, states, actions = truth(np.random.default_rng(6), T=10)
    msgs = [m for m in stream('ns', steps)
            if not (m[0] == 'equilibrium' and m[1] == S + 4 * DT)]   # step 4 has no set-point
    episodes, asm = assemble_messages(msgs, SPEC)
    assert asm.dropped_steps == {'no_match:equilibrium': 1}
    assert [e.T for e in episodes] == [3, 5]
    np.testing.assert_allclose(episodes[0].actions, actions[:3], atol=1e-12)
    np.testing.assert_allclose(episodes[1].actions, actions[5:], atol=1e-12)
    # a new segment: its yaw is unwrapped afresh from (-pi, pi]
    expected = states[5:].copy()
    expected[:, 1] -= 2 * math.pi
    np.testing.assert_allclose(episodes[1].states, expected, atol=1e-12)


def test_malformed_values_of_the_new_types():
    steps, _, _ = truth(np.random.default_rng(8), T=6)
    msgs = stream('ns', steps)
    t2 = S + 2 * DT
    bad = []
    for topic, ns, m in msgs:
        if topic == 'forward' and ns == t2 + ARRIVAL_DELAY:
            m.data = [0.5]                                     # index 1 used: too short
        if topic == 'wrench' and ns == S + 3 * DT:
            m.wrench.force.z = float('nan')
        if topic == 'odom' and ns == S + 4 * DT:
            m.pose.pose.orientation.z = m.pose.pose.orientation.w = 0.0
        if topic == 'gripper' and ns == S + 5 * DT + ARRIVAL_DELAY:
            bad.append((topic, 0, m))                          # no receive time: zero stamp
            continue
        bad.append((topic, ns, m))
    asm = Assembler(SPEC)
    for m in bad:
        asm.push(*m)
    asm.flush()
    assert dict(asm.skipped) == {'wrong_size': 1, 'non_finite': 1, 'bad_quaternion': 1,
                                 'zero_stamp': 1}
    assert 'index 1' in asm.last_detail['wrong_size']
    assert asm.dropped_steps == {'no_match:forward': 1, 'no_match:wrench': 1,
                                 'bad_trigger:odom': 1, 'no_match:gripper': 1}


@pytest.mark.parametrize('mutate, key', [
    (lambda d: d['topics']['gripper'].pop('stamp'),
     r'topics.gripper.stamp: std_msgs/msg/Float64 has no header: set `stamp: arrival`'),
    (lambda d: d['topics']['odom'].update(stamp='sometimes'), 'topics.odom.stamp: must be'),
    (lambda d: d['action'][3].pop('index'), r'action\[3\].index: a std_msgs/msg/Float64MultiArray'),
    (lambda d: d['action'][3].update(index=-1), r'action\[3\].index'),
    (lambda d: d['state'][3].update(index=0), r'state\[3\].index: only for'),
    (lambda d: d['state'][3].update(field='force.w'),
     r'state\[3\].field: .force.w. is not a field of geometry_msgs/msg/WrenchStamped '
     r'\(one of force.x, force.y'),
    (lambda d: d['state'][0].update(field='pose.position.x'),
     r'state\[0\].field: .pose.position.x. is not a field of nav_msgs/msg/Odometry'),
    (lambda d: d['state'][3].update(joint='j1'), r'state\[3\].joint: only for'),
    (lambda d: d['state'][3].update(unwrap=True), r'state\[3\].unwrap: only for angles'),
    (lambda d: d['state'][0].update(setpoint=True), r'state\[0\].setpoint: only for action'),
    (lambda d: d['action'][0].update(setpoint='yes'), r'action\[0\].setpoint: must be true'),
])
def test_spec_errors_of_the_new_keys(mutate, key):
    d = copy.deepcopy(SPEC)
    mutate(d)
    with pytest.raises(TaskSpecError, match=key) as exc:
        load_task_spec(d, source='robot.yaml')
    assert str(exc.value).startswith('robot.yaml: ')


def test_spec_properties_of_the_new_keys():
    spec = load_task_spec(SPEC)
    assert spec.arrival_topics == {'gripper', 'forward'}
    assert spec.setpoint_actions
    assert [c.setpoint for c in spec.action] == [True, True, True, False]
    assert spec.action[3].index == 1
    assert load_task_spec(spec.to_dict()) == spec
