"""Recorder durability with real processes, real signals and real DDS.

SIGKILL loses at most the documented window (flush_period + one spin-loop tick of what was
received) and ``bag_repair`` makes the bag readable; SIGHUP closes the bag like SIGTERM;
``qos_reliability: auto`` follows the publishers that appear after the recorder started, and
their offered QoS profiles land in metadata.yaml; an installed custom type is recorded.
"""
import importlib.util
import json
import signal
import subprocess
import time

import pytest
import yaml

from ros_helpers import PY, ros_env, start, stop, wait_for
from star_ros import bags

pytestmark = [pytest.mark.dds, pytest.mark.slow]

HAVE_INTERFACES = importlib.util.find_spec('star_ros_interfaces') is not None
FLUSH = 0.1          # s, the recorder's flush_period in these tests
TICK = 0.05          # s, the spin loop's longest wait between ticks (run_node)
SLACK = 0.25         # s, DDS delivery and scheduling on a loaded 2-core machine

# A publisher of numbered messages: waits until a subscriber matched, publishes COUNT at
# RATE Hz, then reports publish times (time.monotonic, shared by all processes) and the QoS
# of the subscriptions it saw, as JSON on its last stdout line.
PUBLISHER = r'''
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy
topic, count, rate, reliability, kind = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4], sys.argv[5]
wait = float(sys.argv[6]) if len(sys.argv) > 6 else 30.0
rclpy.init()
node = rclpy.create_node('numbered_publisher_' + topic.strip('/'))
if kind == 'phase':
    from star_ros_interfaces.msg import PhaseEstimate as Msg
else:
    from std_msgs.msg import Int32 as Msg
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                 reliability=ReliabilityPolicy.RELIABLE if reliability.startswith('reliable')
                 else ReliabilityPolicy.BEST_EFFORT,
                 durability=DurabilityPolicy.TRANSIENT_LOCAL if reliability.endswith('+latched')
                 else DurabilityPolicy.VOLATILE)
pub = node.create_publisher(Msg, topic, qos)
end = time.monotonic() + wait
while pub.get_subscription_count() < 1 and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.02)
subs = [{'reliability': i.qos_profile.reliability.name.lower(),
         'durability': i.qos_profile.durability.name.lower()}
        for i in node.get_subscriptions_info_by_topic(topic)]
print('publishing', time.monotonic(), flush=True)
times, t0 = [], time.monotonic()
for i in range(count):
    msg = Msg()
    if kind == 'phase':
        msg.phase_names, msg.posterior, msg.step = ['a', 'b'], [0.5, 0.5], i
        msg.header.stamp.sec = i
    else:
        msg.data = i
    pub.publish(msg)
    times.append(time.monotonic())
    delay = t0 + (i + 1) / rate - time.monotonic()
    if delay > 0:
        time.sleep(delay)
time.sleep(0.3)
print(json.dumps({'times': times, 'subscriptions': subs}), flush=True)
rclpy.shutdown()
'''


def _recorder(tmp_path, env, storage, topics, name='bag', **params):
    out = tmp_path / name
    args = [PY, '-m', 'star_ros.nodes.recorder', '--ros-args', '-p', f'topics:={topics}',
            '-p', f'output:={out}', '-p', f'storage:={storage}', '-p', 'discovery_period:=0.05',
            '-p', f'flush_period:={FLUSH}']
    for k, v in params.items():
        args += ['-p', f'{k}:={v}']
    proc = start(args, env)
    assert wait_for(lambda: out.exists(), timeout=30), stop(proc)
    return proc, out


def _publisher(env, topic, count, rate, reliability='reliable', kind='int', wait=30.0):
    return subprocess.Popen([PY, '-c', PUBLISHER, topic, str(count), str(rate), reliability, kind,
                             str(wait)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_publishing(pub) -> float:
    line = pub.stdout.readline()
    assert line.startswith('publishing'), (line, pub.stderr.read() if pub.poll() is not None else '')
    return float(line.split()[1])


def _report(pub) -> dict:
    # read through the text wrapper: readline() in _wait_publishing may have buffered the rest
    # already, which communicate() (reading the raw pipes) would not see
    out, err = pub.stdout.read(), pub.stderr.read()
    pub.wait(timeout=60)
    assert pub.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _int32_cdr(i: int) -> bytes:
    T = bags.typestore().types
    return bytes(bags.typestore().serialize_cdr(T['std_msgs/msg/Int32'](data=i),
                                                 'std_msgs/msg/Int32'))


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_sigkill_loses_at_most_the_flush_window_and_repair_restores_the_bag(tmp_path, storage):
    env = ros_env(tmp_path)
    rec, bag = _recorder(tmp_path, env, storage, '[numbers]')
    pub = _publisher(env, 'numbers', count=3000, rate=1000)
    try:
        t_start = _wait_publishing(pub)
        time.sleep(max(0.0, t_start + 1.5 - time.monotonic()))
        t_kill = time.monotonic()
        rc, _, err = stop(rec, signal.SIGKILL)
        assert rc == -signal.SIGKILL, err
        report = _report(pub)
    finally:
        stop(rec, signal.SIGKILL)
        if pub.poll() is None:
            pub.kill()
    # before repair: refused, pointing at the repair command
    with pytest.raises(bags.BagError, match='bag_repair'):
        list(bags.read_raw(bag))
    fixed = subprocess.run([PY, '-m', 'star_ros.bags.repair', str(bag)], env=env,
                           capture_output=True, text=True, timeout=60)
    assert fixed.returncode == 0, fixed.stderr
    raw = [data for _, _, _, data in bags.read_raw(bag)]
    n = len(raw)
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:            # an independent reader agrees
        assert [bytes(d) for _, _, d in r.messages()] == raw
    # a reliable local stream: the bag is the first n messages, byte for byte
    assert raw == [_int32_cdr(i) for i in range(n)]
    # everything published before the window preceding the kill survived
    window = FLUSH + TICK + SLACK
    must_have = sum(1 for t in report['times'] if t <= t_kill - window)
    assert must_have > 500, (must_have, 'the publisher did not get going before the kill')
    assert n >= must_have, (n, must_have)
    before_kill = sum(1 for t in report['times'] if t <= t_kill)
    print(f'{storage}: {n} messages survived SIGKILL; {before_kill} had been published before '
          f'it ({before_kill - n} = {(before_kill - n) / 1000:.3f} s at 1 kHz lost), '
          f'{must_have} more than {window:.2f} s before it')


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_sighup_closes_the_bag_like_sigterm(tmp_path, storage):
    env = ros_env(tmp_path)
    rec, bag = _recorder(tmp_path, env, storage, '[numbers]', qos_reliability='auto')
    pub = _publisher(env, 'numbers', count=500, rate=500)
    try:
        _wait_publishing(pub)
        _report(pub)
        time.sleep(0.3)
    finally:
        rc, _, err = stop(rec, signal.SIGHUP)
        if pub.poll() is None:
            pub.kill()
    assert rc == 0, err
    assert 'wrote 500 messages on 1 topic(s)' in err, err
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 500
    (topic,) = meta['topics_with_message_count']
    assert topic['message_count'] == 500 and topic['topic_metadata']['name'] == '/numbers'
    (offered,) = topic['topic_metadata']['offered_qos_profiles']
    # what discovery tells of a publisher (history and depth are not sent: rosbag2 stores
    # them as unknown / 0 too); lease and deadline infinite
    assert (offered['reliability'], offered['durability'], offered['history'],
            offered['depth'], offered['liveliness']) == ('reliable', 'volatile', 'unknown', 0,
                                                         'automatic')
    assert offered['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert [d for *_, d in bags.read_raw(bag)] == [_int32_cdr(i) for i in range(500)]
    assert not list(bag.glob('*-wal')) and not list(bag.glob('*.unrepaired'))


def test_auto_qos_follows_publishers_that_appear_later_and_custom_types_record(tmp_path):
    env = ros_env(tmp_path)
    kind = 'phase' if HAVE_INTERFACES else 'int'
    rec, bag = _recorder(tmp_path, env, 'mcap', '[reliable,lossy,latched]',
                         qos_reliability='auto')
    time.sleep(1.0)              # the usual order: the recorder runs before any publisher
    pubs = {'reliable': _publisher(env, 'reliable', 200, 200, 'reliable', kind),
            'lossy': _publisher(env, 'lossy', 200, 200, 'best_effort', 'int'),
            'latched': _publisher(env, 'latched', 20, 200, 'reliable+latched', 'int')}
    try:
        for p in pubs.values():
            _wait_publishing(p)
        reports = {t: _report(p) for t, p in pubs.items()}
        time.sleep(0.3)
    finally:
        rc, _, err = stop(rec, signal.SIGTERM)
        for p in pubs.values():
            if p.poll() is None:
                p.kill()
    assert rc == 0, err
    # the recorder's subscriptions as the publishers saw them on the graph
    assert reports['reliable']['subscriptions'] == [
        {'reliability': 'reliable', 'durability': 'volatile'}]
    assert reports['lossy']['subscriptions'] == [
        {'reliability': 'best_effort', 'durability': 'volatile'}]
    assert reports['latched']['subscriptions'] == [
        {'reliability': 'reliable', 'durability': 'transient_local'}]
    reader = bags.open_bag(bag)
    offered = {t: i.offered_qos_profiles[0]['reliability'] for t, i in reader.topics.items()}
    assert offered == {'/reliable': 'reliable', '/lossy': 'best_effort', '/latched': 'reliable'}
    assert reader.topics['/latched'].offered_qos_profiles[0]['durability'] == 'transient_local'
    mt = reader.topics['/reliable'].msgtype
    assert mt == ('star_ros_interfaces/msg/PhaseEstimate' if HAVE_INTERFACES
                  else 'std_msgs/msg/Int32')
    msgs = list(reader.messages(['reliable']))
    assert len(msgs) == 200
    if HAVE_INTERFACES:
        assert [m.msg.step for m in msgs] == list(range(200))
        assert list(msgs[7].msg.phase_names) == ['a', 'b']


def test_a_later_publisher_with_incompatible_qos_is_reported_not_lost_quietly(tmp_path):
    env = ros_env(tmp_path)
    rec, bag = _recorder(tmp_path, env, 'sqlite3', '[numbers]', qos_reliability='auto')
    first = _publisher(env, 'numbers', 100, 200, 'reliable')
    try:
        _wait_publishing(first)
        _report(first)
        # a best-effort publisher joins: the reliable subscription cannot match it
        late = _publisher(env, 'numbers', 50, 200, 'best_effort', wait=2.0)
        _wait_publishing(late)
        assert _report(late)['subscriptions'] == [{'reliability': 'reliable',
                                                   'durability': 'volatile'}]
        time.sleep(0.5)
    finally:
        rc, _, err = stop(rec, signal.SIGINT)
    assert rc == 0, err
    assert 'offer a QoS incompatible with the reliable/volatile subscription' in err, err
    assert 'recorder: /numbers: 1 publisher(s) with incompatible QoS were not recorded' in err, err
    assert bags.bag_topics(bag) == {'/numbers': ('std_msgs/msg/Int32', 100)}
