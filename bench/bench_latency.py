"""Input-to-`phase` latency of the estimator at 1 kHz over real DDS, next to a bare echo node.

Three processes on loopback: this driver publishes ``joint_states`` (sensor_msgs/JointState,
header stamp = send time) at --rate Hz and subscribes to the node's outputs; the node under test
is (a) ``star_ros estimator`` with a small STAR model whose task spec steps on every
``joint_states`` message, or (b) a bare echo node (same executor, same QoS) that answers every
input with one ``phase`` message of the same type (star_ros/msg/PhaseEstimate, K = 3,
pre-built, the input's stamp copied) without assembling or filtering.  Latency = receive time
of ``phase`` minus its header stamp (= the input's stamp).  Loss = inputs without output.
For the estimator the driver also reads ``latency_us_p50`` of its last ``diagnostics`` message
(callback entry to last publish inside the node), which the machine's load moves less.
``node CPU`` is the node's share of a core while the measured messages were sent.

``--trace`` splits each message's latency where it goes: stamp -> the node's callback entry
(driver publish, DDS, the node's wake-up, take and deserialization: ``in``), the callback
(``cb``; for the estimator also its assembler / filter / publish parts), callback exit ->
the driver's receive (``out``), the same for the slowest 1 %, and the cyclic GC's collections
in the node (``gc.callbacks``).  The estimator then runs from this script (as ``ros2 run``
starts it: ``run_node``, the same executor) with its input callback timed.

    .venv/bin/python bench/bench_latency.py [--rate 1000] [--seconds 5] [--executor events]
    .venv/bin/python bench/bench_latency.py --trace                  # where the latency goes
    .venv/bin/python bench/bench_latency.py --rounds 0 --repeat 3    # in-process breakdown only
    .venv/bin/python bench/bench_latency.py --executors events,single_threaded   # interleaved

Prints figures; asserts nothing.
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

from star_ros.nodes.runtime.sandbox import enter_sandbox  # noqa: E402

EXTRA = [a for a in os.environ.get('BENCH_EXTRA', '').split() if a]
JOINTS = [f'right_iiwa_joint_{i}' for i in range(1, 8)]
SPEC = {
    'task': 'bench', 'version': 1,
    'step': {'trigger': 'joint_states', 'tolerance': 0.0, 'episode_gap': 0.5},
    'topics': {'joint_states': {'type': 'sensor_msgs/msg/JointState'}},
    'state': [{'name': 'q1', 'topic': 'joint_states', 'field': 'position', 'joint': JOINTS[0]},
              {'name': 'q2', 'topic': 'joint_states', 'field': 'position', 'joint': JOINTS[1]}],
    'action': [{'name': 'v1', 'topic': 'joint_states', 'field': 'velocity', 'joint': JOINTS[0]}],
    'features': [{'state': 'q1'}, 'bias'],
    'model': {'n_phases': 3, 'dynamics': 'b_only'},
}


def make_model(path: Path) -> None:
    from star_ros.model import StarModel, save_model
    from star_ros.taskspec import load_task_spec
    spec = load_task_spec(SPEC)
    rng = np.random.default_rng(0)
    trajs = []
    for _ in range(5):
        T = 60
        a = rng.uniform(0.5, 1.5, (T, 1)) * 0.01
        s = np.zeros((T + 1, 2))
        for t in range(T):
            g = 0.5 if s[t, 0] < 0.2 else (1.5 if s[t, 0] < 0.4 else 0.1)
            s[t + 1] = s[t] + [g * a[t, 0], 0.0] + rng.normal(0, 1e-4, 2)
        trajs.append((s, a))
    model = StarModel(n_phases=3, dynamics='b_only', features=spec.feature_spec(),
                      random_state=0, max_iter=30).fit(trajs)
    save_model(path, model, metadata={'task_spec': spec.to_dict()})


class Trace:
    """Per input message: its stamp, callback entry and exit (time.time_ns, the clock of the
    stamps), and the cyclic GC's collections (start, duration, generation), written to an
    .npz file when the node stops.  array.array appends: no Python objects kept per step."""

    def __init__(self, path: str):
        import array
        import gc
        self.path = path
        self.cols = {k: array.array('q') for k in ('stamp', 'entry', 'exit')}
        self.gc = {k: array.array('q') for k in ('gc_start', 'gc_ns', 'gc_gen')}
        self._gc_t0 = 0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase, info):
        if phase == 'start':
            self._gc_t0 = time.time_ns()
        else:
            self.gc['gc_start'].append(self._gc_t0)
            self.gc['gc_ns'].append(time.time_ns() - self._gc_t0)
            self.gc['gc_gen'].append(info['generation'])

    def wrap(self, fn):
        from star_ros.assembler import stamp_of
        entry, exit_, stamp = (self.cols[k].append for k in ('entry', 'exit', 'stamp'))
        now = time.time_ns

        def traced(msg):
            t = now()
            fn(msg)
            exit_(now())
            entry(t)
            stamp(stamp_of(msg))      # a message, or its CDR bytes (raw subscription)
        return traced

    def stage(self, name, fn):
        """``fn`` timed (its durations in ns, column ``stage_<name>``)."""
        col = self.cols.setdefault(f'stage_{name}', __import__('array').array('q'))
        add, now = col.append, time.perf_counter_ns

        def timed(*args):
            t = now()
            r = fn(*args)
            add(now() - t)
            return r
        return timed

    def save(self) -> None:
        np.savez(self.path, **{k: np.frombuffer(v, dtype=np.int64) if len(v) else
                               np.zeros(0, np.int64) for k, v in {**self.cols, **self.gc}.items()})


def estimator_traced_main(model: str, executor: str, trace_file: str) -> int:
    """The estimator as `ros2 run` starts it (run_node, its executor, gc.freeze), with its
    input callback timed by a Trace."""
    from star_ros.nodes.runtime import run_node
    from star_ros.nodes.estimator import EstimatorNode
    trace = Trace(trace_file)

    class TracedEstimator(EstimatorNode):
        def _callback(self, topic):
            return trace.wrap(super()._callback(topic))

        def _install(self, lm):
            super()._install(lm)
            self.asm.push = trace.stage('assembler', self.asm.push)
            lm.filter.update = trace.stage('filter', lm.filter.update)
            self.out.publish_estimate = trace.stage('publish', self.out.publish_estimate)
    argv = ['estimator', '--ros-args', '-p', f'model_file:={model}', '-p',
            f'executor:={executor}', '-p', 'publish_covariance:=true']
    try:
        return run_node('estimator', TracedEstimator, argv, executor=executor)
    finally:
        trace.save()


def echo_main(executor: str, trace_file: str = '') -> int:
    """The bare echo node: joint_states -> phase (one PhaseEstimate per input, stamp copied)."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from star_ros.msg import PhaseEstimate
    from star_ros.nodes.runtime import input_qos, output_qos
    stop = []
    signal.signal(signal.SIGINT, lambda *a: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node('echo')
    pub = node.create_publisher(PhaseEstimate, 'phase', output_qos(10))
    m = PhaseEstimate(phase_names=['a', 'b', 'c'], posterior=[0.2, 0.3, 0.5],
                      prior=[0.2, 0.3, 0.5], most_likely=2)
    m.header.frame_id = 'bench'

    def cb(msg):
        m.header.stamp = msg.header.stamp
        pub.publish(m)
    trace = Trace(trace_file) if trace_file else None
    node.create_subscription(JointState, 'joint_states', trace.wrap(cb) if trace else cb,
                             input_qos(100))
    if executor == 'events':
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor()
    ex.add_node(node)
    while not stop:
        ex.spin_once(timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    if trace:
        trace.save()
    return 0


def drive(label: str, rate: float, seconds: float, warmup: int = 300, pid: int = 0):
    """Publish joint_states at `rate`, collect phase; return figures (with the CPU share of
    process `pid` while the measured messages were sent, when given)."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from star_ros.msg import PhaseEstimate
    from rclpy.experimental import EventsExecutor
    node = Node(f'bench_driver_{label}')
    ex = EventsExecutor()
    ex.add_node(node)
    pub = node.create_publisher(JointState, 'joint_states',
                                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    rx = {}

    def on_phase(msg):
        rx[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = time.time_ns()
    diag = {}

    def on_diag(msg):
        diag.update((kv.key, kv.value) for kv in msg.status[0].values)
    node.create_subscription(PhaseEstimate, 'phase', on_phase, QoSProfile(depth=10000))
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, QoSProfile(depth=10))
    end = time.monotonic() + 20
    while time.monotonic() < end and not (pub.get_subscription_count() > 0 and
                                          node.count_publishers('phase') > 0):
        ex.spin_once(timeout_sec=0.05)
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.01)
    msg = JointState()
    msg.name = JOINTS
    n = warmup + int(rate * seconds)
    period = 1.0 / rate
    sent = []
    t0 = time.perf_counter()
    late = 0
    cpu = [0.0, 0.0]
    for i in range(n):
        if i == warmup:
            cpu = [_cpu(pid) if pid else float('nan'), time.perf_counter()]
        target = t0 + i * period
        while True:
            now = time.perf_counter()
            if now >= target:
                break
            ex.spin_once(timeout_sec=min(0.0005, target - now))
        if now - target > 0.002:
            late += 1
        x = 0.6 * (i % 600) / 600
        msg.position = [x, 0.1, 0, 0, 0, 0, 0]
        msg.velocity = [0.01, 0, 0, 0, 0, 0, 0]
        msg.effort = []
        ns = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        pub.publish(msg)
        sent.append(ns)
    t_send = time.perf_counter() - t0
    cpu_share = ((_cpu(pid) if pid else float('nan')) - cpu[0]) / (time.perf_counter() - cpu[1])
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.01)
    node.destroy_node()
    in_node = float(diag.get('latency_us_p50', 'nan'))   # the last 2000 steps: no warm-up
    meas = sent[warmup:]
    lat = np.array([rx[s] - s for s in meas if s in rx]) / 1e3
    lost = len(meas) - lat.size
    return {'label': label, 'sent': len(meas), 'lost': lost, 'send_rate': n / t_send,
            'late_sends': late,
            'p50': float(np.percentile(lat, 50)) if lat.size else float('nan'),
            'p99': float(np.percentile(lat, 99)) if lat.size else float('nan'),
            'max': float(lat.max()) if lat.size else float('nan'),
            'in_node': in_node, 'cpu': cpu_share, 'stamps': meas, 'rx': rx}


def where_the_time_goes(r: dict, trace_file: str) -> str:
    """One line per round from a node's Trace: p50 / p99 of stamp -> callback entry (driver
    publish, DDS, the node's wake-up, take and deserialization), entry -> exit (the callback),
    exit -> driver receive (DDS back, the driver's wake-up), the slowest 1 % split the same
    way, and the GC's collections."""
    t = np.load(trace_file)
    rx = r['rx']
    entry = dict(zip(t['stamp'].tolist(), zip(t['entry'].tolist(), t['exit'].tolist())))
    rows = [(s, *entry[s], rx[s]) for s in r['stamps'] if s in rx and s in entry]
    if not rows:
        return 'no traced messages'
    a = np.array(rows, dtype=np.int64)
    parts = {'in': a[:, 1] - a[:, 0], 'cb': a[:, 2] - a[:, 1], 'out': a[:, 3] - a[:, 2]}
    total = a[:, 3] - a[:, 0]
    slow = total >= np.percentile(total, 99)
    txt = ', '.join(f'{k} {np.percentile(v, 50) / 1e3:.0f}/{np.percentile(v, 99) / 1e3:.0f}'
                    for k, v in parts.items())
    share = ' + '.join(f'{k} {v[slow].mean() / 1e3:.0f}' for k, v in parts.items())
    t0, t1 = a[0, 0], a[-1, 3]
    in_run = (t['gc_start'] >= t0) & (t['gc_start'] <= t1)
    gcs = t['gc_ns'][in_run]
    gens = np.bincount(t['gc_gen'][in_run], minlength=3)
    gc_txt = (f'GC {gcs.size} collections (gen {gens[0]}/{gens[1]}/{gens[2]}), max '
              f'{gcs.max() / 1e3:.0f} us, total {gcs.sum() / 1e6:.1f} ms' if gcs.size
              else 'GC 0 collections')
    stages = [k for k in t.files if k.startswith('stage_')]
    if stages:
        txt += ' (' + ', '.join(f'{k[6:]} {np.percentile(t[k], 50) / 1e3:.0f}/'
                                f'{np.percentile(t[k], 99) / 1e3:.0f}' for k in stages) + ')'
    return (f'p50/p99 us: {txt}; slowest 1 % (>= {np.percentile(total, 99) / 1e3:.0f} us) '
            f'mean {share}; {gc_txt}')


def breakdown(model: Path, rate: float, n: int = 2000) -> None:
    """Where the time of one step goes: an EstimatorNode in this process, driven directly at
    `rate` (idle between steps, as at 1 kHz over DDS), with a matched subscriber on `phase`."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from star_ros.msg import PhaseEstimate
    from star_ros.nodes.estimator import EstimatorNode
    node = EstimatorNode(parameter_overrides=[Parameter('model_file', value=str(model))])
    spent = {'assembler': [], 'filter update': [], 'publish phase': []}

    def timed(key, fn):
        def wrapper(*a):
            t = time.perf_counter_ns()
            r = fn(*a)
            spent[key].append(time.perf_counter_ns() - t)
            return r
        return wrapper
    online = node.lm.filter         # the OnlineFilter the node steps (instance attribute wins)
    online.update = timed('filter update', online.update)
    node.out.publish_estimate = timed('publish phase', node.out.publish_estimate)
    node.asm.push = timed('assembler', node.asm.push)
    cb = node._callback('joint_states')
    listener = rclpy.create_node('bench_listener')
    listener.create_subscription(PhaseEstimate, 'phase', lambda m: None, QoSProfile(depth=10000))
    end = time.monotonic() + 10
    while time.monotonic() < end and node.pubs['phase'].get_subscription_count() == 0:
        time.sleep(0.05)
    time.sleep(0.5)
    msg = JointState()
    msg.name = JOINTS
    raw = 'joint_states' in getattr(node.asm, 'raw_topics', ())   # as the subscription delivers
    for i in range(n):
        msg.position = [0.6 * (i % 600) / 600, 0.1, 0, 0, 0, 0, 0]
        msg.velocity = [0.01, 0, 0, 0, 0, 0, 0]
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i // 1000, (i % 1000) * 1_000_000
        cb(serialize_message(msg) if raw else msg)
        time.sleep(1.0 / rate)
    whole = np.percentile(list(node.lat_us), 50)
    p50 = {k: np.percentile(v, 50) / 1e3 for k, v in spent.items()}
    parts = ', '.join(f'{k} {v:.0f}' for k, v in p50.items())
    print(f'in-process step at {rate:.0f} Hz (p50 us, load average {os.getloadavg()[0]:.2f}): '
          f'whole callback {whole:.0f}; {parts}; the rest (the node\'s own) '
          f'~{whole - sum(p50.values()):.0f}')
    listener.destroy_node()
    node.destroy_node()


def node_commands(args, executor: str, model: Path, tmp: Path) -> dict:
    """label -> the command line of the node under test, on ``executor``."""
    me = str(Path(__file__).resolve())
    nodes = {
        'echo': [sys.executable, me, '--echo', '--executor', executor],
        'estimator': [sys.executable, '-m', 'star_ros.nodes.estimator', '--ros-args',
                      '-p', f'model_file:={model}', '-p', f'executor:={executor}',
                      '-p', 'publish_covariance:=true', *EXTRA],
    }
    if args.trace:
        nodes['echo'] += ['--trace-file', str(tmp / f'echo_{executor}.npz')]
        nodes['estimator'] = [sys.executable, me, '--executor', executor, '--traced-estimator',
                              str(model), '--trace-file', str(tmp / f'estimator_{executor}.npz')]
    return nodes


def run_rounds(args, executors, model: Path, tmp: Path, env: dict) -> list:
    """Every round runs each node on each executor in turn, so that background load hits
    them all alike."""
    results = []
    for rnd in range(args.rounds):
        for executor in executors:
            for label, cmd in node_commands(args, executor, model, tmp).items():
                proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                        stderr=(None if os.environ.get('BENCH_VERBOSE')
                                                else subprocess.DEVNULL),
                                        start_new_session=True)
                try:
                    r = drive(f'{label}', args.rate, args.seconds, pid=proc.pid)
                    r.update(round=rnd, executor=executor)
                    results.append(r)
                finally:
                    os.killpg(proc.pid, signal.SIGINT)
                    try:
                        proc.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        os.killpg(proc.pid, signal.SIGKILL)
                        proc.wait()
                if args.trace:
                    r['trace'] = where_the_time_goes(r, str(tmp / f'{label}_{executor}.npz'))
    return results


def report(args, executors, results: list) -> None:
    """The table of every run, then the medians per node and executor and the ratios."""
    print(f'input -> phase latency at {args.rate:.0f} Hz, {args.rounds} rounds x '
          f'{args.seconds:.0f} s per node over DDS (executors {", ".join(executors)}, '
          f'interleaved; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}):')
    print(f'{"node":>10} {"executor":>15} {"round":>5} {"sent":>6} {"lost":>5} {"p50 us":>8} '
          f'{"p99 us":>8} {"max us":>8} {"node CPU":>8} {"late tx":>7} {"in-node p50":>11}')
    for r in results:
        print(f'{r["label"]:>10} {r["executor"]:>15} {r["round"]:>5} {r["sent"]:>6} '
              f'{r["lost"]:>5} {r["p50"]:>8.0f} {r["p99"]:>8.0f} {r["max"]:>8.0f} '
              f'{r["cpu"]:>7.0%} {r["late_sends"]:>7} {r["in_node"]:>11.0f}')
        if 'trace' in r:
            print(f'{"":>16} {r["trace"]}')
    summary = {}
    for executor in executors:
        for label in ('echo', 'estimator'):
            rs = [r for r in results if r['label'] == label and r['executor'] == executor]
            m = {k: float(np.median([r[k] for r in rs])) for k in ('p50', 'p99', 'cpu', 'in_node')}
            m.update(lost=sum(r['lost'] for r in rs), sent=sum(r['sent'] for r in rs))
            summary[label, executor] = m
            print(f'{label:>10} {executor:>15} median p50 {m["p50"]:.0f} us, median p99 '
                  f'{m["p99"]:.0f} us, lost {m["lost"]} of {m["sent"]}, median CPU '
                  f'{m["cpu"]:.0%}' + (f', median in-node p50 {m["in_node"]:.0f} us'
                                       if label == 'estimator' else ''))
        e, x = summary['echo', executor], summary['estimator', executor]
        print(f'{executor}: estimator/echo p50 {x["p50"] / e["p50"]:.2f}x, p99 '
              f'{x["p99"] / e["p99"]:.2f}x (target <= 1.1x); estimator loss {x["lost"]} '
              f'(target 0)')
    for a, b in zip(executors, executors[1:]):
        x, y = summary['estimator', b], summary['estimator', a]
        print(f'estimator {b} / {a}: p50 {x["p50"] / y["p50"]:.2f}x, p99 '
              f'{x["p99"] / y["p99"]:.2f}x, CPU {x["cpu"] / y["cpu"]:.2f}x, in-node p50 '
              f'{x["in_node"] / y["in_node"]:.2f}x')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rate', type=float, default=1000.0)
    ap.add_argument('--seconds', type=float, default=4.0)
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--executor', default='events', choices=['events', 'single_threaded'])
    ap.add_argument('--executors', default='',
                    help='comma-separated executors measured interleaved in every round '
                         '(e.g. events,single_threaded); default: --executor')
    ap.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--traced-estimator', default='', help=argparse.SUPPRESS)
    ap.add_argument('--trace-file', default='', help=argparse.SUPPRESS)
    ap.add_argument('--trace', action='store_true',
                    help='time each message in the nodes (stamp -> callback -> receive) and '
                         'their GC collections; the estimator runs from this script then')
    ap.add_argument('--breakdown', action='store_true',
                    help='also time the parts of one step in this process')
    ap.add_argument('--repeat', type=int, default=1,
                    help='with --rounds 0: the breakdown alone, this many times')
    args = ap.parse_args()
    if args.echo:
        return echo_main(args.executor, args.trace_file)
    if args.traced_estimator:
        return estimator_traced_main(args.traced_estimator, args.executor, args.trace_file)
    executors = [e for e in (args.executors or args.executor).split(',') if e]
    bad = [e for e in executors if e not in ('events', 'single_threaded')]
    if bad:
        ap.error(f'--executors: {", ".join(bad)}: not events or single_threaded')
    tmp = Path(tempfile.mkdtemp(prefix='star_ros_bench_'))
    env = enter_sandbox(tmp / 'ros', pythonpath=[REPO])
    model = tmp / 'bench.npz'
    make_model(model)
    import rclpy
    rclpy.init()
    if args.rounds == 0:            # the in-process breakdown only (A/B runs of the step's code)
        for _ in range(max(1, args.repeat)):
            breakdown(model, args.rate)
        rclpy.try_shutdown()
        return 0
    results = run_rounds(args, executors, model, tmp, env)
    if args.breakdown:
        breakdown(model, args.rate)
    rclpy.try_shutdown()
    report(args, executors, results)
    return 0


def _cpu(pid: int) -> float:
    """CPU seconds (user + system) of a process, from /proc."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return float('nan')


if __name__ == '__main__':
    sys.exit(main())
