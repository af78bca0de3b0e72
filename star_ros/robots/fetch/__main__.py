"""``python -m star_ros.robots.fetch --out DIR --episodes N --seed S``: record Fetch pushes.

Writes one rosbag2 bag per episode (``DIR/fetch_push_NNN``), ``DIR/labels.csv`` (stamp_ns,
phase), ``DIR/contacts.csv`` and ``DIR/dataset.json``, and prints what it recorded.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m star_ros.robots.fetch', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', type=Path, required=True, help='dataset directory')
    ap.add_argument('--episodes', type=int, default=16, help='episodes to record (16)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the episodes (0)')
    ap.add_argument('--first-index', type=int, default=0,
                    help='index of the first episode (bags and stamps continue from it)')
    ap.add_argument('--storage', choices=['sqlite3', 'mcap'], default='sqlite3')
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f'--episodes: at least 1, not {args.episodes}')
    try:
        from .bag import record_dataset
        bags = record_dataset(args.out, args.episodes, args.seed, args.storage, args.first_index)
    except ImportError as exc:
        print(f'fetch: error: the robots extra is not installed ({exc}); '
              'pip install -e .[robots]', file=sys.stderr)
        return 2
    except FileExistsError as exc:
        print(f'fetch: error: {exc}', file=sys.stderr)
        return 2
    info = json.loads((args.out / 'dataset.json').read_text())['episodes'][-len(bags):]
    steps = sum(e['n_transitions'] for e in info)
    push = sum(e['phase_counts']['push'] for e in info)
    stuck = sum(e['stuck_steps'] for e in info)
    print(f'fetch: {len(bags)} episodes, {steps} steps ({100 * push / steps:.1f} % push, '
          f'{100 * stuck / steps:.1f} % touching a block at rest) -> {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
