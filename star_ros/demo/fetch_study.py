"""A robot this project did not write: gymnasium-robotics' Fetch arm pushing a block (MuJoCo).

Per seed: record pushes in random directions into rosbag2 bags (``star_ros.robots.fetch``),
read them back through the assembler with ``config/fetch_push.yaml``, choose K by the
trainer's ``--phases auto`` rule (``star_ros.evaluation.k_rules``; every rule's choice and
BIC beside it), fit STAR and the ARHMM at the K of every rule and at the true K
(same options, the spec's dynamics groups: the arm's own tracking shared by all phases, the
block switching, the contact force transition-only) and score them on held-out bags against
the physics ground truth (strict and ±1-step segmentation; block-position forecast error by
horizon from the filtered posterior at points inside each episode).  Skipped, with the
reason, when the ``robots`` extra (mujoco, gymnasium-robotics) is not installed.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from star_ros.model import StarModel, save_model
from star_ros.evaluation.k_rules import CV_RESTARTS, DEFAULT_RULE, RULES, choose, choose_all
from star_ros.evaluation.k_scores import cross_validate_scores
from star_ros.evaluation.scoring import prediction_errors_by_horizon
from star_ros.model.describe import implausible_phases

from . import evaluation
from .pipeline import DemoConfig, Progress, jsonable, trajs_of

SPEC = 'config/fetch_push.yaml'
CANDIDATES = (1, 2, 3, 4)
HORIZON = 10                # steps (0.4 s at 25 Hz)
FORECAST_EVERY = 5          # a forecast starts every 5 steps of a held-out episode
FORECAST_SAMPLES = 20
BLOCK = ('block_x', 'block_y')
FORCE_FEATURES = ['force_x', 'force_y']     # the ablation's extra transition features


def spec_path() -> Path:
    return Path(__file__).resolve().parents[2] / SPEC


def available() -> str | None:
    """None if the Fetch simulation can run, else why not."""
    try:
        import gymnasium_robotics  # noqa: F401
        import mujoco  # noqa: F401
    except ImportError as exc:
        return f'the robots extra is not installed ({exc}); pip install -e .[robots]'
    return None


def model_options(spec, seed: int, restarts: int) -> dict:
    """StarModel options from the spec's ``model:`` section (the trainer's defaults)."""
    m = spec.model
    return dict(dynamics=m.get('dynamics', 'b_only'), features=spec.feature_spec(),
                dynamics_groups=m.get('dynamics_groups'), sticky=float(m.get('sticky', 0.0)),
                state_names=spec.state_names, action_names=spec.action_names,
                n_restarts=restarts, random_state=seed)


# ---------------------------------------------------------------------------- forecasts
def forecast_errors(model: StarModel, episodes, dims, rng, horizon: int = HORIZON,
                    every: int = FORECAST_EVERY, n_samples: int = FORECAST_SAMPLES) -> np.ndarray:
    """(horizon + 1,) mean Euclidean error of the position ``dims`` over sampled forecasts.

    A forecast starts every ``every`` steps t of an episode (from t = 1, with a full horizon
    left) through the library call :meth:`StarModel.forecast` (the one ``evaluate`` and the
    MPC use): the filtered phase prior of the prefix s_0..s_t, then ``n_samples`` futures
    drawn from the model under the recorded actions (transition-only dimensions as a random
    walk about their last value).  The error is the mean over the samples, so a model is
    scored on its predictive distribution, not only on its mean."""
    errs = []
    for ep in episodes:
        S, A = np.asarray(ep.states, dtype=float), np.asarray(ep.actions, dtype=float)
        for t0 in range(1, A.shape[0] - horizon + 1, every):
            fc = model.forecast(S[:t0 + 1], A[:t0], A[t0:t0 + horizon], n_samples=n_samples,
                                rng=rng)
            e = np.linalg.norm(fc.samples[:, :, dims] - S[t0 + 1:t0 + 1 + horizon, dims], axis=2)
            errs.append(np.concatenate([[0.0], e.mean(0)]))
    return np.mean(errs, axis=0)


# ---------------------------------------------------------------------------- one seed
def record(out: Path, seed: int, n_train: int, n_test: int):
    from star_ros.robots.fetch.bag import record_dataset
    train = record_dataset(out / 'train', n_train, seed=seed)
    test = record_dataset(out / 'test', n_test, seed=seed, first_index=n_train)
    return train, test


def fit(spec, K: int, transitions: str, train, seed: int, restarts: int) -> StarModel:
    model = StarModel(n_phases=K, transitions=transitions, **model_options(spec, seed, restarts))
    return model.fit(trajs_of(train))


def choose_K(spec, train, seed: int, folds: int, rule: str = DEFAULT_RULE,
             restarts: int = CV_RESTARTS) -> dict:
    """K by ``rule`` (the trainer's ``--phases-rule``, its CV fits of ``restarts`` EM starts as
    the trainer's ``--phases-restarts``; every rule's choice and the score table are kept
    beside it, with BIC)."""
    table = cross_validate_scores(trajs_of(train), CANDIDATES, n_folds=folds, horizon=HORIZON,
                                  model_kw=dict(model_options(spec, seed, restarts),
                                                transitions='star'))
    res = choose(table, rule)
    bics = {int(k): float(v) for k, v in table['bic'].items()}
    return {'rule': rule, 'chosen': res['chosen'], 'best_mean': res['best'],
            'by_rule': choose_all(table), 'bic_choice': min(bics, key=bics.get), 'bic': bics,
            'shortfall': res['shortfall'], 'standard_errors': res['standard_errors'],
            'table': table}


def scores(model, train, test, rng) -> dict:
    """Held-out segmentation and forecast errors; the phases flagged on the training data."""
    seg = evaluation.segmentation_report(model, test)
    dims = [model.state_names.index(n) for n in BLOCK]
    paths = [np.asarray(model.predict((e.states, e.actions))) for e in train]
    return {'strict': seg['strict'], 'tolerant': seg['tolerant'],
            'forecast_mm': (1e3 * forecast_errors(model, test, dims, rng)).tolist(),
            # evaluate's figure beside it: RMS of the mixture mean from every step
            'mean_forecast_rms_mm': [0.0] + [1e3 * v for v in prediction_errors_by_horizon(
                model, test, HORIZON, dims, model.state_names)['rmse']],
            'implausible': implausible_phases(model.params_, paths, model.state_names,
                                              model.action_names)}


def run_seed(out: Path, seed: int, cfg: DemoConfig, progress: Progress) -> dict:
    from star_ros.assembler import trajectories_from_bags
    from star_ros.taskspec import load_task_spec
    t0 = time.monotonic()
    spec = load_task_spec(spec_path())
    train_bags, test_bags = record(out / 'bags', seed, cfg.fetch_train, cfg.fetch_test)
    train = trajectories_from_bags(train_bags, spec)
    test = trajectories_from_bags(test_bags, spec)
    t_rec = time.monotonic() - t0
    n_true = len(np.unique(np.concatenate([e.labels for e in train])))
    choice = choose_K(spec, train, seed, cfg.cv_folds, cfg.k_rule, cfg.k_restarts)
    res = {'seed': seed, 'n_train': len(train), 'n_test': len(test), 'true_phases': n_true,
           'record_seconds': t_rec, 'k_selection': choice, 'models': {}}
    rng = np.random.default_rng(seed)
    # the models at the K of every rule, so the table shows what each rule's choice costs
    for K in sorted({n_true, *choice['by_rule'].values()}):
        for kind in ('star', 'arhmm'):
            model = fit(spec, K, kind, train, seed, cfg.fetch_restarts)
            res['models'][f'{kind}_K{K}'] = scores(model, train, test, rng)
            save_model(out / 'models' / f'fetch_{kind}_K{K}.npz', model, {'task_spec': spec.to_dict()})
    # ablation: the contact force as a transition feature too (transition-only channel)
    force = load_task_spec({**spec.raw, 'features': list(spec.raw['features']) + FORCE_FEATURES},
                           source=f'{SPEC} + force features')
    model = fit(force, n_true, 'star', train, seed, cfg.fetch_restarts)
    res['models'][f'star_K{n_true}_force'] = scores(model, train, test, rng)
    # ablation: without the distance terms (`norm`), the features linear in the state
    linear = [f for f in spec.raw['features'] if not (isinstance(f, dict) and 'norm' in f)]
    if len(linear) < len(spec.raw['features']):
        plain = load_task_spec({**spec.raw, 'features': linear},
                               source=f'{SPEC} without the distance features')
        model = fit(plain, n_true, 'star', train, seed, cfg.fetch_restarts)
        res['models'][f'star_K{n_true}_no_distance'] = scores(model, train, test, rng)
    res['seconds'] = time.monotonic() - t0
    progress.info(f'fetch seed {seed}: K chosen {choice["chosen"]} (true {n_true}), '
                  f'{res["seconds"]:.0f} s')
    return res


def _job(job):
    out, seed, cfg, verbose = job
    return run_seed(Path(out), seed, cfg, Progress(enabled=verbose, prefix=f'fetch {seed}: '))


def run_fetch_study(out: Path, cfg: DemoConfig, progress: Progress) -> dict:
    """Every seed of the Fetch study (one process per core); ``{'skipped': reason}`` when the
    simulator is not installed."""
    why = available()
    if why:
        progress.info(f'fetch study skipped: {why}')
        return {'skipped': why}
    import multiprocessing as mp
    import threading
    progress.stage(f'a robot written by others: Fetch pushing (MuJoCo), seeds {list(cfg.seeds[:3])}')
    t0 = time.monotonic()
    jobs = [(str(out / 'fetch' / f'seed_{s}'), int(s), cfg, progress.enabled) for s in cfg.seeds[:3]]
    workers = min(cfg.workers, len(jobs))
    if workers > 1 and 'fork' in mp.get_all_start_methods() and threading.active_count() == 1:
        with mp.get_context('fork').Pool(workers, maxtasksperchild=1) as pool:
            seeds = pool.map(_job, jobs, chunksize=1)
    else:
        seeds = [_job(j) for j in jobs]
    res = jsonable({'seeds': seeds, 'seconds': time.monotonic() - t0})
    (out / 'fetch').mkdir(parents=True, exist_ok=True)
    (out / 'fetch' / 'fetch.json').write_text(json.dumps(res, indent=1))
    return res


def main(argv=None) -> int:
    """``python -m star_ros.demo.fetch_study --out DIR``: the study alone, figures printed."""
    import argparse
    from .report_fetch import fetch_section
    ap = argparse.ArgumentParser(prog='python -m star_ros.demo.fetch_study', description=main.__doc__)
    ap.add_argument('--out', type=Path, required=True, help='output directory (bags, models, fetch.json)')
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    ap.add_argument('--workers', type=int, default=None, help='processes (default: one per core)')
    ap.add_argument('--phases-rule', choices=list(RULES), default=DEFAULT_RULE,
                    help=f'the rule choosing K (default {DEFAULT_RULE}; every rule\'s choice is '
                         'printed beside it)')
    ap.add_argument('--quick', action='store_true',
                    help='the test suite\'s sizes (10 + 4 episodes per seed, 3 folds, 2 restarts)')
    args = ap.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        ap.error(f'{args.out} is not empty: a bag is never overwritten; choose another --out')
    kw = dict(seeds=tuple(args.seeds), k_rule=args.phases_rule,
              **({'workers': args.workers} if args.workers else {}))
    cfg = DemoConfig.quick(**kw) if args.quick else DemoConfig(**kw)
    res = run_fetch_study(args.out, cfg, Progress())
    print('\n'.join(fetch_section(res)))
    return 0 if 'skipped' not in res else 1


if __name__ == '__main__':
    raise SystemExit(main())
