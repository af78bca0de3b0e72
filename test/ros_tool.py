"""Test helper process: replay bags onto DDS (exact CDR bytes) and collect a node's outputs.

    python test/ros_tool.py --bag B [--bag B2 ...] --out result.json [--rate 20]
        [--outputs phase,phase/change,...] [--expect N] [--quiet 1.5] [--timeout 30]
        [--no-wait-subs]

Waits until every replayed topic has a subscriber and every output topic a publisher, plays the
bags (log-time deltas divided by --rate, gaps capped at 50 ms), then collects outputs until
--expect messages arrived on the first output topic or nothing arrived for --quiet seconds,
writes JSON {topic: [message dicts with 'rx' receive time]} and exits.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))


def _stamp(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def to_dict(msg):
    name = type(msg).__name__
    if name == 'PhaseEstimate':
        return {'stamp': _stamp(msg.header), 'frame_id': msg.header.frame_id,
                'phase_names': list(msg.phase_names), 'posterior': list(msg.posterior),
                'prior': list(msg.prior), 'most_likely': msg.most_likely,
                'switch_probability': msg.switch_probability,
                'log_likelihood': msg.log_likelihood, 'episode': msg.episode, 'step': msg.step}
    if name == 'PhaseChange':
        return {'stamp': _stamp(msg.header), 'previous': msg.previous, 'current': msg.current,
                'previous_name': msg.previous_name, 'current_name': msg.current_name,
                'probability': msg.probability, 'episode': msg.episode, 'step': msg.step}
    if name == 'StatePrediction':
        return {'stamp': _stamp(msg.header), 'state_names': list(msg.state_names),
                'mean': list(msg.mean), 'covariance': list(msg.covariance),
                'episode': msg.episode, 'step': msg.step}
    if name == 'Float64MultiArray':
        return {'data': list(msg.data), 'dims': [(d.label, d.size) for d in msg.layout.dim]}
    if name in ('Int32', 'Float64'):
        return {'data': msg.data}
    if name == 'JointState':
        return {'stamp': msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                'name': list(msg.name), 'position': list(msg.position)}
    if name == 'DiagnosticArray':
        out = []
        for st in msg.status:
            out.append({'name': st.name, 'level': int.from_bytes(st.level, 'little')
                        if isinstance(st.level, bytes) else int(st.level),
                        'message': st.message, 'hardware_id': st.hardware_id,
                        'keys': [kv.key for kv in st.values],
                        'values': {kv.key: kv.value for kv in st.values}})
        return {'status': out, 'stamp': _stamp(msg.header)}
    return {'repr': repr(msg)}


OUT_TYPES = {
    'phase': 'star_ros_interfaces/msg/PhaseEstimate',
    'phase/change': 'star_ros_interfaces/msg/PhaseChange',
    'predicted_state': 'star_ros_interfaces/msg/StatePrediction',
    'diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
TOPIC = {'diagnostics': '/diagnostics'}     # absolute; the others relative to the namespace


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--bag', action='append', default=[])
    ap.add_argument('--out', required=True)
    ap.add_argument('--rate', type=float, default=20.0)
    ap.add_argument('--outputs', default='phase')
    ap.add_argument('--expect', type=int, default=0)
    ap.add_argument('--quiet', type=float, default=1.5)
    ap.add_argument('--timeout', type=float, default=30.0)
    ap.add_argument('--no-wait-subs', action='store_true')
    ap.add_argument('--min-subs', type=int, default=1,
                    help='subscribers each watched topic must have before playing')
    ap.add_argument('--unwatched', default='true_phase',
                    help='topics replayed without waiting for a subscriber')
    args = ap.parse_args()

    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.experimental import EventsExecutor

    from star_ros.bags import read_raw
    from star_ros.nodes.runtime import import_msg

    messages = []
    for b in args.bag:
        messages.extend(read_raw(b))
    messages.sort(key=lambda m: m[2]) if len(args.bag) > 1 else None
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node('star_ros_test_feeder')
    ex = EventsExecutor()
    ex.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {}
    for topic, mt, _, _ in messages:
        if topic not in pubs:
            pubs[topic] = node.create_publisher(import_msg(mt), topic.lstrip('/'), qos)
    got, subs = {}, {}
    outputs = [o for o in args.outputs.split(',') if o]
    for o in outputs:
        got[o] = []

        def cb(msg, o=o):
            d = to_dict(msg)
            d['rx'] = time.time()
            got[o].append(d)
        subs[o] = node.create_subscription(import_msg(OUT_TYPES[o]), TOPIC.get(o, o), cb,
                                           QoSProfile(depth=10000))

    deadline = time.monotonic() + args.timeout

    def spin_for(sec):
        end = time.monotonic() + sec
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=min(0.01, max(0.0, end - time.monotonic())))

    while time.monotonic() < deadline:
        ok = all(subs[o].get_publisher_count() > 0 for o in outputs)   # matched here
        if not args.no_wait_subs:
            skip = {'/' + t.lstrip('/') for t in args.unwatched.split(',') if t}
            ok = ok and all(p.get_subscription_count() >= args.min_subs for t, p in pubs.items()
                            if t not in skip)
        if ok:
            break
        spin_for(0.05)
    else:
        print('ros_tool: timed out waiting for matches', file=sys.stderr)
    spin_for(1.0)   # the node learns of our readers too (it publishes only to subscribed outputs)
    t_start = time.monotonic()
    prev_log = None
    for topic, mt, log, raw in messages:
        if prev_log is not None and args.rate > 0:
            dt = min((log - prev_log) / 1e9 / args.rate, 0.05)
            if dt > 0:
                spin_for(dt)
        prev_log = log
        pubs[topic].publish(raw)
    first = outputs[0] if outputs else None
    last_n, last_change = -1, time.monotonic()
    while time.monotonic() < deadline:
        spin_for(0.05)
        n = len(got[first]) if first else 0
        if n != last_n:
            last_n, last_change = n, time.monotonic()
        done = args.expect and first and len(got[first]) >= args.expect
        if done or time.monotonic() - last_change > args.quiet:
            spin_for(0.2)
            if 'diagnostics' in got:      # one more diagnostics message after the last output
                t_done, end = time.time(), time.monotonic() + 3.0
                while time.monotonic() < end and not any(
                        d['rx'] > t_done for d in got['diagnostics']):
                    spin_for(0.05)
            break
    with open(args.out, 'w') as f:
        json.dump({'outputs': got, 'published': len(messages),
                   'play_time': time.monotonic() - t_start}, f)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
