"""A/B of the estimator's in-process step: this tree against a baseline tree, in ONE process.

The baseline's ``star_ros`` package (``--baseline DIR``: a checkout of another commit, e.g.
``git archive <commit> | tar -x -C DIR``) is copied to a temporary directory as
``star_ros_baseline`` (its absolute imports rewritten), and an ``EstimatorNode`` of each tree
is built with the model of ``bench_latency.py`` (one step per ``joint_states`` message, a
matched subscriber on ``phase``).  The same serialized messages then go through both nodes'
input callbacks, alternating A, B, A, B at --rate Hz (idle between steps, as at 1 kHz over
DDS), so that the machine's load hits both alike; the nodes' own per-step latency
(callback entry to last publish, ``lat_us``) is compared.  Prints p50 / p90 of each and the
ratio B / A; asserts nothing.

    .venv/bin/python bench/bench_step_ab.py --baseline /path/to/old/tree [--steps 3000] [--rate 1000]
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'bench'))

from bench_latency import JOINTS, make_model  # noqa: E402

_IMPORT = re.compile(r'^(\s*(?:from|import)\s+)star_ros\b(?!_)', re.M)


def baseline_package(tree: Path, into: Path) -> str:
    """``tree``/star_ros copied to ``into``/star_ros_baseline with its absolute import
    statements rewritten (strings such as the model file's format name stay)."""
    dst = into / 'star_ros_baseline'
    shutil.copytree(tree / 'star_ros', dst, ignore=shutil.ignore_patterns('__pycache__'))
    for f in dst.rglob('*.py'):
        f.write_text(_IMPORT.sub(r'\1star_ros_baseline', f.read_text()))
    return 'star_ros_baseline'


def node_of(package: str, model: Path):
    import importlib
    from rclpy.parameter import Parameter
    mod = importlib.import_module(f'{package}.nodes.estimator')
    return mod.EstimatorNode(f'{package}_estimator',
                             parameter_overrides=[Parameter('model_file', value=str(model))])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--baseline', required=True, type=Path, help='a star_ros tree (repo root)')
    ap.add_argument('--steps', type=int, default=3000)
    ap.add_argument('--rate', type=float, default=1000.0)
    args = ap.parse_args()
    import rclpy
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from star_ros.msg import PhaseEstimate
    tmp = Path(tempfile.mkdtemp(prefix='star_ros_ab_'))
    sys.path.insert(0, str(tmp))
    base = baseline_package(args.baseline.resolve(), tmp)
    model = tmp / 'bench.npz'
    make_model(model)
    rclpy.init()
    nodes = {'A (baseline)': node_of(base, model), 'B (this tree)': node_of('star_ros', model)}
    listener = rclpy.create_node('ab_listener')
    listener.create_subscription(PhaseEstimate, 'phase', lambda m: None, QoSProfile(depth=10000))
    end = time.monotonic() + 10
    while time.monotonic() < end and not all(
            n.pubs['phase'].get_subscription_count() > 0 for n in nodes.values()):
        time.sleep(0.05)
    time.sleep(0.5)
    cbs = {k: n._callback('joint_states') for k, n in nodes.items()}
    msg = JointState()
    msg.name = JOINTS
    for i in range(args.steps):
        msg.position = [0.6 * (i % 600) / 600, 0.1, 0, 0, 0, 0, 0]
        msg.velocity = [0.01, 0, 0, 0, 0, 0, 0]
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i // 1000, (i % 1000) * 1_000_000
        raw = serialize_message(msg)
        for k in (list(cbs) if i % 2 else list(cbs)[::-1]):    # who goes first alternates
            cbs[k](raw)
            time.sleep(0.5 / args.rate)
    p = {k: np.percentile(list(n.lat_us), [50, 90]) for k, n in nodes.items()}
    print(f'estimator step in-process, {args.steps} steps each, interleaved at {args.rate:.0f} Hz '
          f'(load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs):')
    for k, (p50, p90) in p.items():
        print(f'  {k:14s} p50 {p50:6.1f} us   p90 {p90:6.1f} us   ({len(nodes[k].lat_us)} kept)')
    (a50, a90), (b50, b90) = p.values()
    print(f'  ratio B/A      p50 {b50 / a50:.3f}      p90 {b90 / a90:.3f}')
    for n in (*nodes.values(), listener):
        n.destroy_node()
    rclpy.try_shutdown()
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
