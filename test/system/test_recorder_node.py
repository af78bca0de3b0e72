"""recorder: raw subscriptions -> rosbag2 bags that read back with rosbags, closed on signals."""
import subprocess

import pytest
import yaml

from ros_helpers import PY, ros_env, start
from star_ros import bags as bagstore

pytestmark = [pytest.mark.dds, pytest.mark.slow]


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_recorded_bag_equals_what_was_published(recorded_bags, tiny_data, storage):
    out, rc, _, err = recorded_bags[storage]
    assert rc == 0, err
    assert 'wrote 488 messages on 3 topic(s)' in err, err
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == storage
    assert meta['message_count'] == 488
    src = {}
    for topic, mt, _, raw in bagstore.read_raw(tiny_data['bag']):
        src.setdefault(topic, []).append(raw)
    got = {}
    for topic, mt, _, raw in bagstore.read_raw(out):
        got.setdefault(topic, []).append(raw)
    assert sorted(got) == ['/command', '/hand_pose', '/true_phase']
    for topic in src:                       # exact CDR bytes, in order, nothing lost
        assert got[topic] == src[topic], topic
    assert bagstore.bag_topics(out)['/hand_pose'] == ('geometry_msgs/msg/PoseStamped', 164)
    # and they decode with the strict rosbags decoder
    assert sum(1 for _ in bagstore.read_messages(out)) == 488


def test_startup_errors(tmp_path):
    env = ros_env(tmp_path)
    (tmp_path / 'exists').mkdir()
    cases = {
        'nothing': [],
        'exists': ['-p', 'topics:=[a=std_msgs/msg/Int32]', '-p', f'output:={tmp_path / "exists"}'],
        'badtype': ['-p', 'topics:=[a=std_msgs/msg/Nope]', '-p', f'output:={tmp_path / "x"}'],
        'storage': ['-p', 'topics:=[a]', '-p', 'storage:=zip', '-p', f'output:={tmp_path / "y"}'],
    }
    procs = {k: start([PY, '-m', 'star_ros.nodes.recorder', '--ros-args', *v], env)
             for k, v in cases.items()}
    res = {k: p.communicate(timeout=30) + (p.returncode,) for k, p in procs.items()}
    for k, (_, err, rc) in res.items():
        assert rc == 2, (k, err)
        lines = [l for l in err.splitlines() if l.strip()]
        assert len(lines) == 1 and lines[0].startswith('recorder: error: '), (k, err)
    assert 'nothing to record' in res['nothing'][1]
    assert 'exists already' in res['exists'][1]
    assert 'std_msgs/msg/Nope' in res['badtype'][1]
    assert 'storage' in res['storage'][1]


def test_help_needs_no_ros():
    p = subprocess.run([PY, '-m', 'star_ros.nodes.recorder', '--help'], capture_output=True,
                       text=True, timeout=30)
    assert p.returncode == 0 and 'qos_reliability' in p.stdout


def test_recorder_node_is_importable_and_subclassable_in_process(tmp_path):
    """RecorderNode is a module-level rclpy Node: a subclass runs in a process of our own,
    beside a publisher node on one executor, and writes the bag on close()."""
    import time as _time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import Int32

    from star_ros.nodes.recorder import RecorderNode

    class CountingRecorder(RecorderNode):
        def _callback(self, resolved):
            inner = super()._callback(resolved)

            def cb(data):
                self.seen = getattr(self, 'seen', 0) + 1
                inner(data)
            return cb

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        out = tmp_path / 'inproc'
        rec = CountingRecorder('inproc_recorder', namespace='arm', context=ctx,
                               parameter_overrides=[
                                   Parameter('topics', value=['ticks=std_msgs/msg/Int32']),
                                   Parameter('output', value=str(out)),
                                   Parameter('discovery_period', value=0.05)])
        pub_node = rclpy.create_node('ticker', namespace='arm', context=ctx)
        pub = pub_node.create_publisher(Int32, 'ticks', 10)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(rec)
        ex.add_node(pub_node)
        end = _time.monotonic() + 20
        while pub.get_subscription_count() < 1 and _time.monotonic() < end:
            rec.tick(_time.monotonic())
            ex.spin_once(timeout_sec=0.02)
        for i in range(20):
            pub.publish(Int32(data=i))
            ex.spin_once(timeout_sec=0.02)
        while getattr(rec, 'seen', 0) < 20 and _time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        rec.close()
        rec.destroy_node()
        pub_node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert rec.seen == 20
    assert [m.msg.data for m in bagstore.read_messages(out)] == list(range(20))
    assert bagstore.bag_topics(out) == {'/arm/ticks': ('std_msgs/msg/Int32', 20)}


def test_set_reliability_subscribes_at_start_auto_waits_for_a_publisher(tmp_path):
    """A known type and qos_reliability reliable: the subscription exists before any publisher
    (nothing a publisher sends after the recorder started can fall into the discovery poll);
    auto: none until a publisher's QoS is known, like ros2 bag record."""
    import time as _time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import Int32
    from star_ros import bags as bagstore
    from star_ros.nodes.recorder import RecorderNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        recs = {mode: RecorderNode(f'rec_{mode}', context=ctx, parameter_overrides=[
                    Parameter('topics', value=[f'{mode}_ticks=std_msgs/msg/Int32']),
                    Parameter('output', value=str(tmp_path / mode)),
                    Parameter('qos_reliability', value=mode),
                    Parameter('discovery_period', value=3600.0)])      # no second poll
                for mode in ('reliable', 'auto')}
        assert list(recs['reliable'].subs) == ['reliable_ticks']
        assert recs['auto'].subs == {} and list(recs['auto'].pending) == ['auto_ticks']
        pub_node = rclpy.create_node('ticker', context=ctx)
        pub = pub_node.create_publisher(Int32, 'reliable_ticks', 10)
        ex = SingleThreadedExecutor(context=ctx)
        for n in (*recs.values(), pub_node):
            ex.add_node(n)
        end = _time.monotonic() + 20
        while pub.get_subscription_count() < 1 and _time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        for i in range(10):
            pub.publish(Int32(data=i))
        while recs['reliable'].activity < 10 and _time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        for rec in recs.values():
            rec.close()
            rec.destroy_node()
        pub_node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert [m.msg.data for m in bagstore.read_messages(tmp_path / 'reliable')] == list(range(10))
