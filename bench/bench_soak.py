"""Soak: N minutes of a 1 kHz sim-like stream into the estimator and the recorder over real DDS.

This driver publishes ``joint_states`` (sensor_msgs/JointState, reliable, header stamp
= the nominal send time t0 + i / rate, so that the stamps are an exact 1 ms grid whatever the
driver's jitter) at --rate Hz for --minutes (default 10), as the simulator's arm does; the
estimator (the small STAR model of ``bench_latency.py``, one step per message) and the
recorder (``joint_states`` and the estimator's ``phase``) run as their own processes.
Printed at the end: messages sent, estimator outputs received (loss), the estimator's own
loss accounting from its last ``/diagnostics`` status (steps, ``missed_steps`` -- the
trigger-stamp gaps, which on this exact grid are the inputs lost before the node -- and how
many statuses were WARN for missed steps), messages in the recorder's bag after SIGINT
(loss), input -> ``phase`` latency percentiles (from the actual send time), RSS of both
nodes (start of the soak, end, growth) and their CPU.  A progress line goes to stderr every
--report seconds.  Prints figures; asserts nothing.

    .venv/bin/python bench/bench_soak.py [--minutes 10] [--rate 1000] [--storage sqlite3] [--gaps N]
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'bench'))

from bench_latency import JOINTS, _cpu, make_model  # noqa: E402


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float('nan')


def _phase_subscription(node, on_stamp):
    """Subscribe to the estimator's stamped output, whatever this branch publishes: ``phase``
    with a header (star_ros_interfaces/PhaseEstimate), else ``phase/stamped`` (JointState)."""
    from rclpy.qos import QoSProfile
    from star_ros.nodes.runtime import import_msg
    types = dict(node.get_topic_names_and_types())
    ns = node.get_namespace().rstrip('/')
    phase_types = types.get(f'{ns}/phase', [])
    topic, mt = ('phase', phase_types[0]) if any('PhaseEstimate' in t for t in phase_types) \
        else ('phase/stamped', 'sensor_msgs/msg/JointState')

    def cb(msg):
        on_stamp(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    node.create_subscription(import_msg(mt), topic, cb, QoSProfile(depth=10000))
    return topic


def drive(args, procs) -> dict:
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    node = Node('soak_driver')
    ex = EventsExecutor()
    ex.add_node(node)
    pub = node.create_publisher(JointState, 'joint_states',
                                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    end = time.monotonic() + 60
    while time.monotonic() < end and not (
            pub.get_subscription_count() >= 2 and node.count_publishers('phase') > 0):
        ex.spin_once(timeout_sec=0.05)
    if pub.get_subscription_count() < 2:
        raise SystemExit('soak: estimator and recorder did not both subscribe within 60 s')
    n = int(args.rate * args.minutes * 60)
    latency_us = np.full(n + 10, np.nan)
    got = {'n': 0}

    def on_stamp(stamp_ns):     # latency from the send time of the message with this stamp
        now_ns, i = time.time_ns(), got['n']
        j = (stamp_ns - got['wall0']) // got['period_ns'] if 'wall0' in got else -1
        if i < latency_us.size and 0 <= j < n:
            latency_us[i] = (now_ns - int(got['sent_ns'][j])) / 1e3
        got['n'] = i + 1
    topic = _phase_subscription(node, on_stamp)
    diag = _diagnostics_subscription(node)
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.01)
    msg = JointState()
    msg.name = JOINTS
    msg.velocity = [0.01, 0, 0, 0, 0, 0, 0]
    period = 1.0 / args.rate
    period_ns = int(round(1e9 / args.rate))
    sent_ns = np.zeros(n, dtype=np.int64)     # actual send time of message i (wall clock)
    # --gaps: messages left out at evenly spaced steps (never the first few: the detector
    # needs some intervals to learn the step)
    omit = set(np.linspace(n * 0.05, n * 0.95, args.gaps).astype(int).tolist()) \
        if args.gaps else set()
    samples = []

    def sample(t):
        samples.append((t, {k: (rss_mb(p.pid), _cpu(p.pid)) for k, p in procs.items()}))
    t0 = time.perf_counter()
    wall0 = time.time_ns()
    got['wall0'], got['period_ns'], got['sent_ns'] = wall0, period_ns, sent_ns
    sample(0.0)
    next_report, late = args.report, 0
    for i in range(n):
        target = t0 + i * period
        while True:
            now = time.perf_counter()
            if now >= target:
                break
            ex.spin_once(timeout_sec=min(0.0005, target - now))
        if now - target > 0.002:
            late += 1
        if i in omit:           # a deliberate gap in the stream: the detector must see it
            continue
        msg.position = [0.6 * (i % 600) / 600, 0.1, 0, 0, 0, 0, 0]
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(wall0 + i * period_ns,
                                                                1_000_000_000)
        sent_ns[i] = time.time_ns()
        pub.publish(msg)
        if now - t0 >= next_report:
            sample(now - t0)
            rss = ', '.join(f'{k} {v[0]:.1f} MB' for k, v in samples[-1][1].items())
            print(f'soak: {now - t0:6.0f} s: sent {i + 1}, {topic} received {got["n"]}; RSS {rss}',
                  file=sys.stderr, flush=True)
            next_report += args.report
    t_send = time.perf_counter() - t0
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    sample(time.perf_counter() - t0)
    node.destroy_node()
    lat = latency_us[:min(got['n'], latency_us.size)]
    lat = lat[np.isfinite(lat)]
    n_sent = n - len(omit)
    return {'sent': n_sent, 'omitted': len(omit), 'received': got['n'], 'topic': topic,
            'send_rate': n_sent / t_send,
            'late': late, 'latency': lat, 'samples': samples, 'seconds': t_send, 'diag': diag}


def _diagnostics_subscription(node) -> dict:
    """The estimator's status on /diagnostics: the last key/values and, per level, how many
    statuses came (and how many WARNed of missed steps), with the first such message."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile
    diag = {'last': {}, 'levels': {0: 0, 1: 0, 2: 0}, 'missed_warns': 0, 'first_warn': ''}

    def cb(msg):
        for st in msg.status:
            if 'phase estimation' not in st.name:
                continue
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            diag['levels'][level] = diag['levels'].get(level, 0) + 1
            if level == 1 and 'missed' in st.message:
                diag['missed_warns'] += 1
                diag['first_warn'] = diag['first_warn'] or st.message
            diag['last'] = {kv.key: kv.value for kv in st.values}
    node.create_subscription(DiagnosticArray, '/diagnostics', cb, QoSProfile(depth=100))
    return diag


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--minutes', type=float, default=10.0)
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--storage', default='sqlite3', choices=['sqlite3', 'mcap'])
    ap.add_argument('--report', type=float, default=10.0, help='progress every S seconds')
    ap.add_argument('--gaps', type=int, default=0,
                    help='leave out N single messages, evenly spaced (a known loss that the '
                         "estimator's missed_steps must count)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix='star_ros_soak_'))
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('ROS_DOMAIN_ID', str(60 + os.getpid() % 20))
    env.setdefault('ROS_HOME', str(tmp / 'ros'))
    env.setdefault('ROS_LOG_DIR', str(tmp / 'ros' / 'log'))
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID',
                                           'ROS_HOME', 'ROS_LOG_DIR')})
    model, bag = tmp / 'soak.npz', tmp / 'soak_bag'
    make_model(model)
    cmds = {
        'estimator': [sys.executable, '-m', 'star_ros.nodes.estimator', '--ros-args',
                      '-p', f'model_file:={model}'],
        'recorder': [sys.executable, '-m', 'star_ros.nodes.recorder', '--ros-args',
                     '-p', 'topics:=[joint_states,phase]', '-p', f'output:={bag}',
                     '-p', f'storage:={args.storage}', '-p', 'discovery_period:=0.1'],
    }
    import rclpy
    rclpy.init()
    procs = {k: subprocess.Popen(c, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True, start_new_session=True) for k, c in cmds.items()}
    try:
        r = drive(args, procs)
    finally:
        errs = {}
        for k, p in procs.items():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
            try:
                errs[k] = p.communicate(timeout=60)[1]
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                errs[k] = p.communicate()[1]
        rclpy.try_shutdown()
    from star_ros import bags
    counts = bags.bag_topics(bag)
    recorded = counts.get('/joint_states', ('', 0))[1]
    lat = r['latency']
    (t_first, first), (t_last, last) = r['samples'][1 if len(r['samples']) > 2 else 0], \
        r['samples'][-1]
    print(f'soak: {r["seconds"]:.0f} s at {args.rate:.0f} Hz (achieved send rate '
          f'{r["send_rate"]:.0f} Hz, {r["late"]} sends > 2 ms late), storage {args.storage}, '
          f'{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end')
    print(f'  sent {r["sent"]}' + (f' ({r["omitted"]} left out: --gaps)' if r['omitted'] else '')
          + f'; estimator {r["topic"]} received {r["received"]} '
          f'(lost {r["sent"] - r["received"]}, {(r["sent"] - r["received"]) / r["sent"]:.3%}); '
          f'recorder wrote {recorded} joint_states (lost {r["sent"] - recorded}) and '
          f'{counts.get("/phase", ("", 0))[1]} phase')
    d = r['diag']
    if d['last']:
        steps, missed = int(d['last'].get('steps', 0)), int(d['last'].get('missed_steps', 0))
        lost_in = r['sent'] - steps
        print(f'  estimator diagnostics: {steps} steps (inputs lost before the node: '
              f'{lost_in}, plus {r["omitted"]} left out by the driver); missed_steps {missed} '
              f'(expected {lost_in + r["omitted"]}); skipped_total '
              f'{d["last"].get("skipped_total", "?")}; statuses OK/WARN/ERROR '
              f'{d["levels"].get(0, 0)}/{d["levels"].get(1, 0)}/{d["levels"].get(2, 0)}, '
              f'{d["missed_warns"]} WARN for missed steps'
              + (f' (first: "{d["first_warn"]}")' if d['first_warn'] else ''))
    else:
        print('  estimator diagnostics: no status received')
    if lat.size:
        pct = np.percentile(lat, [50, 90, 99, 99.9])
        print(f'  input -> {r["topic"]} latency: p50 {pct[0]:.0f} us, p90 {pct[1]:.0f} us, '
              f'p99 {pct[2]:.0f} us, p99.9 {pct[3]:.0f} us, max {lat.max():.0f} us')
    for k in procs:
        rss0, cpu0 = first[k]
        rss1, cpu1 = last[k]
        peak = max(s[k][0] for _, s in r['samples'])
        print(f'  {k:>9}: RSS {rss0:.1f} MB at {t_first:.0f} s -> {rss1:.1f} MB at {t_last:.0f} s '
              f'(growth {rss1 - rss0:+.1f} MB, peak {peak:.1f} MB); CPU '
              f'{(cpu1 - cpu0) / max(t_last - t_first, 1e-9):.0%} of a core')
    for k, e in errs.items():
        tail = [l for l in e.splitlines() if 'error' in l.lower() or 'wrote' in l]
        if tail:
            print(f'  {k}: {tail[-1]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
