#!/usr/bin/env python3
"""Print the pepper-mill experiment's decisive figures for some seeds as JSON, at full
precision: every EM start's training objective (direct and remedied), which model was kept,
the held-out firm shares and the split-grasp counts.  For measuring what varies between
machines and settings: run it under different environments and diff the outputs, e.g.

    python scripts/mill_figures.py --seeds 0 1 2 > base.json
    OPENBLAS_CORETYPE=Sandybridge python scripts/mill_figures.py --seeds 0 1 2 > sandy.json
    NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=/tmp/nb python scripts/mill_figures.py ... > generic.json
    python scripts/mill_figures.py --compare base.json sandy.json generic.json
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path


def figures_of(seed: int, quick: bool) -> dict:
    """The kept-model decision of one seed (the direct and remedied starts, no ablation)."""
    from star_ros.assembler import trajectories_from_bags
    from star_ros.demo import mill_study
    from star_ros.demo.pipeline import DemoConfig, Progress, simulate
    from star_ros.taskspec import load_task_spec
    cfg = (DemoConfig.quick if quick else DemoConfig)(seeds=(seed,), workers=1, live=False,
                                                      control=False)
    spec, quiet = load_task_spec('mill'), Progress(enabled=False)
    with tempfile.TemporaryDirectory() as tmp:
        train = trajectories_from_bags(simulate(Path(tmp) / 'train', 'mill', cfg.mill_episodes,
                                                seed + 2000, cfg, quiet), spec)
        held_out = trajectories_from_bags(simulate(Path(tmp) / 'test', 'mill', cfg.mill_test,
                                                   seed + 3000, cfg, quiet), spec)
    kept = mill_study.fit_kept(spec, train, cfg, seed)['STAR']
    h = mill_study.firm_shares(kept.model, spec, held_out)
    split = (lambda models: [mill_study.is_split(mill_study.wrist_coupling(m, spec))  # noqa: E731
                             for m in models])
    return {'seed': seed, 'selected': kept.selected, 'kept_index': kept.kept_index,
            'objectives_direct': [m.training_summary_['objective'] for m in kept.direct],
            'objectives_remedy': [m.training_summary_['objective'] for m in kept.remedied],
            'n_iter_direct': [m.training_summary_['n_iter'] for m in kept.direct],
            'split_direct': split(kept.direct), 'split_remedy': split(kept.remedied),
            'viterbi_share': h['viterbi_share'], 'predicted_share': h['predicted_share']}


def compare(paths: list[Path]) -> None:
    runs = [{r['seed']: r for r in json.loads(p.read_text())} for p in paths]
    base = runs[0]
    for path, run in zip(paths[1:], runs[1:]):
        for seed, r in sorted(run.items()):
            b = base[seed]
            for key in ('selected', 'kept_index', 'split_direct', 'split_remedy',
                        'viterbi_share', 'predicted_share'):
                if r[key] != b[key]:
                    print(f'{path.name} seed {seed}: {key} {b[key]} -> {r[key]}')
            for key in ('objectives_direct', 'objectives_remedy'):
                d = max(abs(x - y) for x, y in zip(r[key], b[key]))
                print(f'{path.name} seed {seed}: {key} max |difference| {d:.3g}')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3, 4])
    ap.add_argument('--quick', action='store_true', help='the reduced demo sizes')
    ap.add_argument('--compare', type=Path, nargs='+', help='compare outputs to the first')
    args = ap.parse_args(argv)
    if args.compare:
        compare(args.compare)
        return 0
    rows = []
    for seed in args.seeds:
        rows.append(figures_of(seed, args.quick))
        print(f'seed {seed} done', file=sys.stderr, flush=True)
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
