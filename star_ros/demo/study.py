"""The demo over several seeds: each seed's experiments in its own process, then the median
and range of every headline figure (``summary.json``), the report and its plots.

A seed s fixes everything random of its run: the simulated pushing trials (training seed s,
test s + 1000), the mill episodes (training s + 2000, held-out s + 3000), the EM starts
(s * 1000 + r), the sampled trajectories and the closed-loop control episodes (push
s + 5000, mill s + 6000), which use the models the seed's study kept.  Seeds are independent, so they run in
parallel (``cfg.workers`` forked processes); the figures do not depend on the number of
workers.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .pipeline import DemoConfig, Progress

# headline figures: name -> (path in a seed's figures, description); their median and range
# over the seeds go into summary.json, the report and the README
HEADLINES = {
    'push_box_end_rms_star_cm': (('push', 'prediction', 'STAR', 'box', 'end_rms_cm'),
                                 'pushing: box end-of-trajectory RMS error, STAR (cm)'),
    'push_box_end_rms_arhmm_cm': (('push', 'prediction', 'ARHMM', 'box', 'end_rms_cm'),
                                  'pushing: box end-of-trajectory RMS error, ARHMM (cm)'),
    'push_box_ratio': (('push', 'ratio', 'box'), 'pushing: box RMS ratio STAR / ARHMM'),
    'push_hand_ratio': (('push', 'ratio', 'hand'), 'pushing: hand RMS ratio STAR / ARHMM'),
    'push_box_ratio_paper_features': (('push', 'ablation', 'ratio', 'box'),
                                      'pushing, paper features only: box RMS ratio STAR / ARHMM'),
    'push_seg_star_test': (('push', 'segmentation', 'STAR', 'test'),
                           'pushing: STAR test segmentation, strict'),
    'push_seg_star_test_tolerant': (('push', 'segmentation', 'STAR', 'test_tolerant'),
                                    'pushing: STAR test segmentation, ±1 step'),
    'push_seg_arhmm_test': (('push', 'segmentation', 'ARHMM', 'test'),
                            'pushing: ARHMM test segmentation, strict'),
    'push_seg_arhmm_test_tolerant': (('push', 'segmentation', 'ARHMM', 'test_tolerant'),
                                     'pushing: ARHMM test segmentation, ±1 step'),
    'push_seg_star_test_paper_features': (('push', 'ablation', 'segmentation', 'STAR', 'test'),
                                          'pushing, paper features only: STAR test segmentation'),
    'push_viterbi_same_paper_features': (('push', 'ablation', 'viterbi_agreement_with_shipped'),
                                         'pushing: test steps with the same STAR Viterbi phase, '
                                         'paper vs shipped features'),
    'push_k_one_se': (('push', 'phase_count', 'chosen'), 'pushing: K by the one-SE rule'),
    'push_k_max_cv': (('push', 'phase_count', 'chosen_by_max_cv'), 'pushing: K of the largest CV log-lik'),
    'push_k_bic': (('push', 'phase_count', 'chosen_by_bic'), 'pushing: K by BIC'),
    'mill_share_viterbi_held_out': (('mill', 'shares', 'held_out', 'viterbi_share'),
                                    'mill, held-out: turned samples in the firm phase (Viterbi)'),
    'mill_share_predicted_held_out': (('mill', 'shares', 'held_out', 'predicted_share'),
                                      'mill, held-out: turned samples in the firm phase (predicted one step ahead)'),
    'mill_share_predicted_held_out_no_yaw': (('mill', 'ablation', 'held_out', 'predicted_share'),
                                             'mill, held-out, without the wrist-yaw feature: firm share (predicted)'),
    'mill_seg_held_out_no_yaw': (('mill', 'ablation', 'segmentation', 'strict'),
                                 'mill, held-out, without the wrist-yaw feature: segmentation, strict'),
    'mill_share_viterbi_train': (('mill', 'shares', 'train', 'viterbi_share'),
                                 'mill, training episodes: firm share (Viterbi)'),
    'mill_seg_held_out': (('mill', 'segmentation', 'held_out', 'strict'),
                          'mill, held-out: segmentation, strict'),
    'mill_seg_held_out_tolerant': (('mill', 'segmentation', 'held_out', 'tolerant'),
                                   'mill, held-out: segmentation, ±1 step'),
    'mill_split_starts': (('mill', 'split_starts'), 'mill: EM starts ending in a split grasp'),
    'mill_split_starts_remedy': (('mill', 'split_starts_remedy'),
                                 'mill: the same with the remedy (K=4 start, merge)'),
    'mill_share_predicted_held_out_direct': (('mill', 'direct_best', 'predicted_share'),
                                             'mill, held-out, best direct K=3 start only: firm share (predicted)'),
}


def _get(tree, path):
    for key in path:
        tree = tree[key]
    return tree


def run_seed(job) -> dict:
    """Every experiment of one seed (in a worker process); writes seeds/seed_<s>/figures.json."""
    out, cfg, seed, verbose = job
    from . import mill_study, push_study
    progress = Progress(enabled=verbose, prefix=f'seed {seed}: ')
    seed_dir = Path(out) / 'seeds' / f'seed_{seed}'
    seed_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    progress.stage('pushing (paper IV-A)')
    push, push_objects = push_study.push_experiment(seed_dir, cfg, seed, progress)
    progress.stage('pepper mill (paper IV-B)')
    mill, mill_objects = mill_study.mill_experiment(seed_dir, cfg, seed, progress)
    mill['split_starts'] = sum(r['split_grasp'] for r in mill['restarts'])
    mill['split_starts_remedy'] = sum(r['split_grasp'] for r in mill['remedy']['restarts'])
    figures = {'seed': seed, 'push': push, 'mill': mill}
    if cfg.control:
        from . import control_study
        trained = {task: (objects['star'], objects['arhmm'])
                   for task, objects in (('push', push_objects), ('mill', mill_objects))}
        figures['control'] = control_study.run_from_demo(seed_dir, cfg, seed, trained, progress)
    figures['seconds'] = time.monotonic() - t0
    (seed_dir / 'figures.json').write_text(json.dumps(figures, indent=1))
    progress.info(f'done in {figures["seconds"]:.1f} s')
    return figures


def _clear_sim_cache():
    from star_ros.sim import dataset
    dataset._TASKS.clear()      # a forked worker builds its own physics client


def run_seeds(out: Path, cfg: DemoConfig, verbose: bool = True) -> list[dict]:
    jobs = [(str(out), cfg, int(s), verbose) for s in cfg.seeds]
    workers = min(cfg.workers, len(jobs))
    if workers > 1 and 'fork' in mp.get_all_start_methods() and threading.active_count() == 1:
        with mp.get_context('fork').Pool(workers, initializer=_clear_sim_cache,
                                         maxtasksperchild=1) as pool:
            return pool.map(run_seed, jobs, chunksize=1)
    return [run_seed(job) for job in jobs]


def aggregate(per_seed: list[dict]) -> dict:
    """Median, range and per-seed values of every headline figure."""
    out = {}
    for name, (path, text) in HEADLINES.items():
        values = [float(_get(f, path)) for f in per_seed]
        out[name] = {'description': text, 'median': float(np.median(values)),
                     'min': float(np.min(values)), 'max': float(np.max(values)),
                     'values': values}
    return out


def pool_control(per_seed: list[dict]) -> dict:
    """The control study of every seed pooled per task (``control_stats.pool_task``)."""
    from .control_stats import pool_task
    tasks = per_seed[0]['control'].keys()
    return {task: pool_task({f['seed']: f['control'][task]['records'] for f in per_seed})
            for task in tasks}


def load_objects(seed_dir: Path) -> dict:
    """The first seed's fitted models and data, read back from its report directory (the
    model files and bags it wrote), for the live part and the tests."""
    from star_ros.assembler import trajectories_from_bags
    from star_ros.model import load_model
    from star_ros.taskspec import load_task_spec
    spec = load_task_spec('push')
    test_bags = sorted(p for p in (seed_dir / 'bags' / 'push_test').iterdir() if p.is_dir())
    return {'spec': spec, 'star': load_model(seed_dir / 'models' / 'push_star.npz'),
            'arhmm': load_model(seed_dir / 'models' / 'push_arhmm.npz'),
            'test': trajectories_from_bags(test_bags, spec), 'test_bags': test_bags}


def run_study(out: Path, cfg: DemoConfig, progress: Progress) -> dict:
    from . import report
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    progress.stage(f'seeds {", ".join(map(str, cfg.seeds))} in {min(cfg.workers, len(cfg.seeds))} '
                   'processes')
    per_seed = run_seeds(out, cfg, progress.enabled)
    results = {'config': cfg, 'seeds': {f['seed']: f for f in per_seed},
               'headline': aggregate(per_seed), 'seconds_seeds': time.monotonic() - t0}
    first = out / 'seeds' / f'seed_{cfg.seed}'
    results['objects'] = load_objects(first)
    if cfg.control:
        results['control'] = pool_control(per_seed)
    if cfg.robots:
        from .fetch_study import run_fetch_study      # a robot written by others (MuJoCo)
        results['fetch'] = run_fetch_study(out, cfg, progress)
    if cfg.live:
        from . import live
        progress.stage(f'live: the estimator node against the simulator over ROS 2 (DDS), '
                       f'seed {cfg.seed}')
        results['live'] = live.run_live(first, results['objects'], cfg, progress)
    progress.stage('report')
    report.write_figures(out, results)
    path = report.write_report(out, results)
    results['seconds_total'] = time.monotonic() - t0
    (out / 'summary.json').write_text(json.dumps(report.summary(results), indent=2))
    progress.info(f'report written to {path} ({results["seconds_total"]:.0f} s)')
    return results


__all__ = ["HEADLINES", "aggregate", "pool_control", "rewrite_report", "run", "run_seed",
           "run_study"]


def run(out: Path, cfg: DemoConfig, progress: Progress | None = None) -> dict:
    """Run every experiment for every seed, write the report directory, return the results
    (``results['seeds'][s]``: the figures of seed s; ``results['objects']``: the fitted
    models and data of the first seed, for the live part and the tests)."""
    return run_study(Path(out), cfg, progress or Progress())


def rewrite_report(out: Path, progress: Progress, cfg: DemoConfig | None = None) -> dict:
    """The report, plots and summary again from a run's ``seeds/seed_<s>/figures.json`` (no
    experiment is rerun).  The configuration, live figures and timings come from its
    summary.json; without one (a run stopped early) from ``cfg``, over the seeds of ``cfg``
    that have their figures."""
    from . import report
    old = {}
    if (out / 'summary.json').exists():
        old = json.loads((out / 'summary.json').read_text())
        cfg = DemoConfig(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in old['config'].items()})
    elif cfg is None:
        raise SystemExit(f'{out}: no summary.json (give the run\'s configuration)')
    done = [s for s in cfg.seeds if (out / 'seeds' / f'seed_{s}' / 'figures.json').exists()]
    if not done:
        raise SystemExit(f'{out}: no seeds/seed_<s>/figures.json of seeds {cfg.seeds}')
    if not old:
        cfg = replace(cfg, seeds=tuple(done), live=False)
        progress.info(f'no summary.json: the report of seeds {done}')
    per_seed = [json.loads((out / 'seeds' / f'seed_{s}' / 'figures.json').read_text())
                for s in cfg.seeds]
    results = {'config': cfg, 'seeds': {f['seed']: f for f in per_seed},
               'headline': aggregate(per_seed),
               'seconds_seeds': old.get('seconds', {}).get('seeds', float('nan')),
               'seconds_total': old.get('seconds', {}).get('total')}
    if cfg.control and all('control' in f for f in per_seed):
        results['control'] = pool_control(per_seed)
    if 'live' in old:
        results['live'] = old['live']
    report.write_figures(out, results)
    path = report.write_report(out, results)
    (out / 'summary.json').write_text(json.dumps(report.summary(results), indent=2))
    progress.info(f'report rewritten: {path}')
    return results

