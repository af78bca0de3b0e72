"""Which rule for K finds the true number of phases, on every robot and seed?

``python -m star_ros.demo.k_rules_study --out DIR [--tasks push mill fetch] [--seeds 0 1 2]``

For each task and seed: the study's training episodes (push: the paper study's 10 pushing
trials; mill: its 15 pepper-mill episodes; fetch: the Fetch study's 16 recorded pushes, or
those of an earlier ``fetch_study --out`` given with ``--fetch-study``), the cross-validated
score table of :func:`star_ros.evaluation.k_scores.cross_validate_scores` with the task's
model options, and the K every rule of :mod:`star_ros.evaluation.k_rules` chooses, against
the number of phases in the ground truth.  Writes ``DIR/k_rules.json`` and prints a table.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from star_ros.evaluation.k_rules import CV_RESTARTS, RULES, choose, choose_all
from star_ros.evaluation.k_scores import cross_validate_scores

from .pipeline import DemoConfig, Progress, jsonable, model_options, simulate, trajs_of

CANDIDATES = {'push': (1, 2, 3, 4, 5), 'mill': (1, 2, 3, 4, 5), 'fetch': (1, 2, 3, 4)}


def _paper_task(task: str, out: Path, seed: int, cfg: DemoConfig, progress: Progress,
                restarts: int = CV_RESTARTS):
    """(episodes, model options) of the paper study's training data for ``task``."""
    from star_ros.assembler import trajectories_from_bags
    from star_ros.taskspec import load_task_spec
    spec = load_task_spec(task)
    n, data_seed = (cfg.push_train, seed) if task == 'push' else (cfg.mill_episodes, seed + 2000)
    bags = simulate(out / f'{task}_{seed}', task, n, data_seed, cfg, progress)
    kw = dict(model_options(spec, cfg, seed, n_restarts=restarts), transitions='star',
              state_names=spec.state_names, action_names=spec.action_names)
    return trajectories_from_bags(bags, spec), kw


def _fetch(out: Path, seed: int, cfg: DemoConfig, fetch_study: Path | None,
           restarts: int = CV_RESTARTS):
    from star_ros.assembler import trajectories_from_bags
    from star_ros.taskspec import load_task_spec

    from . import fetch_study as fs
    spec = load_task_spec(fs.spec_path())
    if fetch_study is not None:
        bags = sorted((fetch_study / 'fetch' / f'seed_{seed}' / 'bags' / 'train').glob('fetch_push_*'))
    else:
        from star_ros.robots.fetch.bag import record_dataset
        bags = record_dataset(out / f'fetch_{seed}', cfg.fetch_train, seed=seed)
    return trajectories_from_bags(bags, spec), dict(fs.model_options(spec, seed, restarts),
                                                   transitions='star')


def task_seed(task: str, seed: int, out: Path, cfg: DemoConfig, progress: Progress,
              fetch_study: Path | None = None, sticky: float | None = None,
              restarts: int = CV_RESTARTS) -> dict:
    """The score table, every rule's K and the true K of one task and seed."""
    t0 = time.monotonic()
    if task == 'fetch':
        episodes, kw = _fetch(out, seed, cfg, fetch_study, restarts)
    else:
        episodes, kw = _paper_task(task, out, seed, cfg, progress, restarts)
    if sticky is not None:
        kw['sticky'] = float(sticky)
    n_true = len(np.unique(np.concatenate([np.asarray(e.labels) for e in episodes])))
    table = cross_validate_scores(trajs_of(episodes), CANDIDATES[task], n_folds=cfg.cv_folds,
                                  model_kw=kw)
    detail = {r: choose(table, r) for r in RULES}
    res = {'task': task, 'seed': seed, 'true_phases': int(n_true), 'n_episodes': len(episodes),
           'by_rule': choose_all(table), 'bic_choice': int(min(table['bic'], key=table['bic'].get)),
           'detail': detail, 'table': table, 'seconds': time.monotonic() - t0}
    progress.info(f'{task} seed {seed}: true K {n_true}, ' + ', '.join(
        f'{r} {k}' for r, k in res['by_rule'].items()) + f', BIC {res["bic_choice"]} '
        f'({res["seconds"]:.0f} s)')
    return res


def retable(saved) -> list[dict]:
    """Results of an earlier run (this study's list, or a fetch_study result) with every
    rule applied again to the saved score tables (JSON keys are strings: K again ints)."""
    rows = saved if isinstance(saved, list) else [
        dict(s, task='fetch', table=s['k_selection']['table']) for s in saved['seeds']]
    out = []
    for r in rows:
        table = {k: ({int(a): b for a, b in v.items()} if isinstance(v, dict) else v)
                 for k, v in r['table'].items()}
        out.append(dict(r, table=table, by_rule=choose_all(table),
                        bic_choice=int(min(table['bic'], key=table['bic'].get))))
    return out


def summary_table(results: list[dict]) -> list[str]:
    """Markdown: one row per task and seed, the K of every rule (hits in bold)."""
    L = ['| task | seed | true K | ' + ' | '.join(RULES) + ' | BIC |',
         '|---|---|---|' + '---|' * (len(RULES) + 1)]
    for r in results:
        cells = [f'**{k}**' if k == r['true_phases'] else str(k) for k in r['by_rule'].values()]
        bic = r['bic_choice']
        L.append(f'| {r["task"]} | {r["seed"]} | {r["true_phases"]} | ' + ' | '.join(cells)
                 + f' | {"**%d**" % bic if bic == r["true_phases"] else bic} |')
    hits = {rule: sum(r['by_rule'][rule] == r['true_phases'] for r in results) for rule in RULES}
    L.append('| hits | | | ' + ' | '.join(f'{hits[r]}/{len(results)}' for r in RULES)
             + f' | {sum(r["bic_choice"] == r["true_phases"] for r in results)}/{len(results)} |')
    return L


def gain_sweep(results: list[dict], fractions) -> list[str]:
    """Markdown: hits of the ``loglik-gain`` rule at other floors (fraction of the best K's
    gain over K = 1; 0 is the plain ``loglik`` rule), in all and per task."""
    from star_ros.evaluation.k_rules import one_standard_error
    tasks = list(dict.fromkeys(r['task'] for r in results))
    L = ['| floor | hits | ' + ' | '.join(tasks) + ' |', '|---|---|' + '---|' * len(tasks)]
    for f in fractions:
        hit = [one_standard_error(r['table']['fold_loglik'], True, float(f))['chosen']
               == r['true_phases'] for r in results]
        per = [f'{sum(h for h, r in zip(hit, results) if r["task"] == t)}/'
               f'{sum(r["task"] == t for r in results)}' for t in tasks]
        L.append(f'| {float(f):.0%} | {sum(hit)}/{len(hit)} | ' + ' | '.join(per) + ' |')
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m star_ros.demo.k_rules_study',
                                 description=__doc__.split('\n\n')[2])
    ap.add_argument('--out', type=Path, required=True)
    ap.add_argument('--tasks', nargs='+', choices=list(CANDIDATES), default=list(CANDIDATES))
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    ap.add_argument('--fetch-study', type=Path, default=None,
                    help='the --out of an earlier fetch_study run: its recorded bags are reused')
    ap.add_argument('--sticky', type=float, default=None,
                    help='the sticky prior of every CV fit (default: each spec\'s)')
    ap.add_argument('--restarts', type=int, default=CV_RESTARTS,
                    help='EM starts of every CV fit, the best kept (default %(default)s, the '
                         'trainer\'s --phases-restarts)')
    ap.add_argument('--tables', type=Path, default=None,
                    help='an earlier run\'s k_rules.json (or a fetch_study fetch.json): apply '
                         'the rules to its score tables again, without fitting')
    ap.add_argument('--sweep', type=float, nargs='+', default=None, metavar='F',
                    help='also print the loglik-gain rule\'s hits at these floors (e.g. 0 0.05 '
                         '0.1 0.15 0.2)')
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.tables is not None:
        results = retable(json.loads(args.tables.read_text()))
    else:
        cfg, progress = DemoConfig(workers=1), Progress()
        results = [task_seed(t, s, args.out, cfg, progress, args.fetch_study, args.sticky,
                             args.restarts)
                   for t in args.tasks for s in args.seeds]
    (args.out / 'k_rules.json').write_text(json.dumps(jsonable(results), indent=1))
    print('\n'.join(summary_table(results)))
    if args.sweep:
        print('\n'.join(['', *gain_sweep(results, args.sweep)]))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
