#!/usr/bin/env python3
"""Print the headline figures of two demo runs side by side (median [min–max] over seeds),
e.g. before and after a change of the simulator's physics:

    python scripts/compare_summaries.py BEFORE/summary.json AFTER/summary.json [--labels a b]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cell(name: str, h: dict) -> str:
    digits = 0 if name.startswith('push_k') or 'split_starts' in name else 3
    return f'{h["median"]:.{digits}f} [{h["min"]:.{digits}f}–{h["max"]:.{digits}f}]'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('summaries', type=Path, nargs=2)
    parser.add_argument('--labels', nargs=2, default=['before', 'after'])
    args = parser.parse_args(argv)
    runs = []
    for path in args.summaries:
        try:
            runs.append(json.loads(path.read_text())['headline'])
        except (OSError, ValueError, KeyError) as exc:
            raise SystemExit(f'compare_summaries: {path}: no headline figures ({exc})')
    print(f'| figure (median [min–max] over seeds) | {args.labels[0]} | {args.labels[1]} |')
    print('|---|---|---|')
    for name, h in runs[0].items():
        other = runs[1].get(name)
        print(f'| {h["description"]} | {cell(name, h)} | {cell(name, other) if other else "-"} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
