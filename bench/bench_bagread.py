"""Bag reading benchmark: N one-episode push bags read and assembled, before/after, one process.

before: the reading path of the previous bag reader (rosbags' AnyReader opened twice per bag,
        once for the topic list and once for the messages, a typestore built per open);
after:  ``star_ros.assembler.load_bag`` now (one open per bag, metadata through PyYAML's C
        loader, messages decoded with the one process-wide typestore).
The two paths run interleaved, ``--repeats`` times each; the minimum is printed, with the
ratio, the CPU time and the load of the machine.  Asserts that both give the same episodes.

    .venv/bin/python bench/bench_bagread.py [--bags 60] [--repeats 3] [--dir DIR]
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from star_ros import bags as bagstore  # noqa: E402
from star_ros.assembler import assemble_messages, load_bag  # noqa: E402
from star_ros.taskspec import load_task_spec  # noqa: E402


def before(path: Path, spec):
    """The previous path: AnyReader for the topics, AnyReader again for the messages."""
    from rosbags.highlevel import AnyReader
    with AnyReader([path], default_typestore=bagstore.typestore()) as r:
        available = {t: (i.msgtype, i.msgcount) for t, i in r.topics.items()}
    wanted = {t for t in available if t.lstrip('/') in set(spec.all_topics())}
    with AnyReader([path], default_typestore=bagstore.typestore()) as r:
        conns = [c for c in r.connections if c.topic in wanted]
        stream = ((c.topic.lstrip('/'), ts, r.deserialize(raw, c.msgtype))
                  for c, ts, raw in r.messages(connections=conns))
        episodes, _ = assemble_messages(stream, spec, source=str(path))
    return episodes


def after(path: Path, spec):
    return load_bag(path, spec).episodes


def timed(fn, bags, spec):
    t, c = time.perf_counter(), time.process_time()
    eps = [e for b in bags for e in fn(b, spec)]
    return time.perf_counter() - t, time.process_time() - c, eps


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bags', type=int, default=60)
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--dir', default=None, help='existing push dataset (else simulated here)')
    args = ap.parse_args()
    if args.dir:
        bags = sorted(Path(args.dir).glob('push_*'))[:args.bags]
    else:
        from star_ros.sim.dataset import write_dataset
        tmp = Path(tempfile.mkdtemp(prefix='bench_bagread_'))
        print(f'simulating {args.bags} push episodes into {tmp} ...', file=sys.stderr)
        bags = write_dataset(tmp, 'push', args.bags, seed=0)
    spec = load_task_spec('push')
    bagstore.typestore()                                   # both paths share it: not timed
    best = {'before': (1e9, 0, None), 'after': (1e9, 0, None)}
    for _ in range(args.repeats):
        for name, fn in (('before', before), ('after', after)):
            wall, cpu, eps = timed(fn, bags, spec)
            if wall < best[name][0]:
                best[name] = (wall, cpu, eps)
    a, b = best['before'][2], best['after'][2]
    assert len(a) == len(b) and all(np.array_equal(x.states, y.states) and
                                    np.array_equal(x.actions, y.actions) for x, y in zip(a, b))
    n_trans = sum(e.T for e in b)
    print(f'{len(bags)} one-episode push bags ({n_trans} transitions), min of {args.repeats}, '
          f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores:')
    for name in ('before', 'after'):
        wall, cpu, _ = best[name]
        print(f'  {name:>6}: {wall:6.3f} s wall, {cpu:6.3f} s CPU, '
              f'{1e3 * wall / len(bags):6.1f} ms per bag')
    print(f'  ratio before/after: {best["before"][0] / best["after"][0]:.1f}x')


if __name__ == '__main__':
    main()
