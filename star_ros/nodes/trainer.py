"""``ros2 run star_ros trainer BAGS... --task config/push.yaml --out model.npz``

Fits a STAR model (or the ARHMM baseline) on rosbag2 bags (sqlite3 or mcap, split or not).
Each bag is read with ``rosbags`` and turned into trajectories by the same assembler the
estimator runs on live topics (one bag may hold several episodes, split by the spec's
``episode_gap``; several bags give several trajectories).  Progress (EM iteration,
log-likelihood) goes to stderr; the model file's metadata holds the task spec (so the estimator
needs only the model file), the bag list and the episode counts; a short report of the learned
phases is printed at the end.  No rclpy needed.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

from . import trainer_checks
from .runtime import default_phase_names, one_line
from .trainer_args import add_phase_arguments, phases_arg
from .trainer_phases import print_accuracy, print_report

NAME = 'trainer'


class TrainerError(RuntimeError):
    pass


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='ros2 run star_ros trainer',
        description=__doc__.split('\n\n', 1)[1].strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='example: ros2 run star_ros trainer data/push/* --task config/push.yaml '
               '--phases 3 --out push.npz')
    ap.add_argument('bags', nargs='+', metavar='BAG',
                    help='rosbag2 bag directories (a directory of bags is expanded)')
    ap.add_argument('--task', required=True, metavar='SPEC.yaml',
                    help='task spec: which topics/fields make the state and action (a path, '
                         'or the name of a shipped spec: push, mill)')
    ap.add_argument('--out', required=True, metavar='MODEL.npz', help='model file to write')
    ap.add_argument('--phases', type=phases_arg, default=None, metavar='K|auto',
                    help='number of phases, or auto: a one-SE rule (--phases-rule) over '
                         'cross-validation of the episodes, every rule and BIC printed beside, '
                         'over --phases-range (default: the spec\'s model.n_phases)')
    add_phase_arguments(ap)
    ap.add_argument('--baseline', choices=['arhmm'], default=None,
                    help='fit the standard ARHMM (state-independent transitions) instead of STAR')
    ap.add_argument('--dynamics', choices=['b_only', 'full'], default=None,
                    help='b_only: A = identity, learn B (paper); full: learn A and B '
                         '(default: the spec\'s model.dynamics, else b_only)')
    ap.add_argument('--restarts', type=int, default=None, metavar='N',
                    help='EM restarts from different initialisations (best kept)')
    ap.add_argument('--max-iter', type=int, default=None, metavar='N', help='EM iterations')
    ap.add_argument('--tol', type=float, default=None, help='EM convergence tolerance')
    ap.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    ap.add_argument('--min-transitions', type=int, default=2, metavar='T',
                    help='ignore trajectories shorter than this (default 2)')
    ap.add_argument('--phase-names', default=None, metavar='A,B,C',
                    help='names of the phases in the fitted order (phase 0 first in time), '
                         'used as given (default: see --name-phases)')
    ap.add_argument('--no-align-labels', action='store_true',
                    help='keep EM\'s phase order even when the bags hold labels (default: '
                         'phases are reordered to best match the labels, so phase i is the '
                         'label i and the spec\'s phase_names apply)')
    ap.add_argument('--allow-partial', action='store_true',
                    help='train on bags whose storage holds fewer messages than their '
                         'metadata lists (damaged or cut off), with a warning; default: refused')
    ap.add_argument('--scheduler', default=None, metavar='ADDRESS',
                    help='fit on a Dask distributed cluster (e.g. tcp://host:8786): the bags '
                         'are read by the workers (paths must be valid there) and only sums '
                         'move; needs the [distributed] extra')
    ap.add_argument('--workers', type=int, default=None, metavar='N',
                    help='fit on a local Dask cluster of N worker processes (bags shared out '
                         'round-robin); ignored with --scheduler')
    ap.add_argument('--threads', type=int, default=None, metavar='N',
                    help='threads of EM and processes reading the bags (default: the cores '
                         'available to the process, within OMP_NUM_THREADS/NUMBA_NUM_THREADS); '
                         'the fit is the same for every N')
    ap.add_argument('--quiet', action='store_true', help='no progress output')
    trainer_checks.add_arguments(ap)
    return ap


def expand_bags(args_bags) -> list[Path]:
    out = []
    for b in args_bags:
        p = Path(b)
        if p.is_dir() and not (p / 'metadata.yaml').exists():
            subs = sorted(q for q in p.iterdir() if (q / 'metadata.yaml').exists())
            if subs:
                out.extend(subs)
                continue
        out.append(p)
    return out


def _progress(quiet: bool):
    """EM progress on stderr: ``callback(iteration, log_likelihood)`` of ``StarModel.fit``.

    A restart begins when the iteration count starts again from 0.
    """
    t0 = time.monotonic()
    restart = {'n': 0}

    def callback(iteration, log_likelihood):
        if iteration == 0:
            restart['n'] += 1
        if quiet:
            return
        extra = f' (restart {restart["n"]})' if restart['n'] > 1 else ''
        print(f'{NAME}: iter {iteration:>4} log-likelihood {log_likelihood:.4f}{extra}  '
              f'({time.monotonic() - t0:.1f} s)', file=sys.stderr, flush=True)
    return callback


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    from star_ros.entry_points import require_packages
    require_packages('numpy', 'scipy', 'numba', 'rosbags', 'yaml')   # before reading any bag
    try:
        return _run(args)
    except (TrainerError, trainer_checks.DataRefused) as exc:
        print(f'{NAME}: error: {exc}', file=sys.stderr)
        return 2


def _run(args) -> int:
    from star_ros.evaluation.episodes import InputError, read_episodes
    from star_ros.taskspec import TaskSpecError, load_task_spec
    try:
        spec = load_task_spec(args.task)
        spec.require_complete()
    except TaskSpecError as exc:
        raise TrainerError(one_line(exc)) from None
    if args.threads is not None and args.threads < 0:
        raise TrainerError(f'--threads must be >= 0 (0: all available cores), not {args.threads}')
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        raise TrainerError(f'{out.parent}: no such directory for --out')
    bags = expand_bags(args.bags)
    if args.scheduler or args.workers:
        if args.phases == 'auto' or args.labels_file:
            raise TrainerError('--phases auto and --labels-file need the episodes here; not '
                               'with --scheduler / --workers')
        return _run_distributed(args, spec, bags, out)
    try:
        trajs, per_bag, label_names = read_episodes(bags, spec, args, NAME)
    except InputError as exc:
        raise TrainerError(str(exc)) from None
    trainer_checks.check_non_finite(per_bag, [b.get('first_skipped', {}) for b in per_bag],
                                    args.non_finite, trainer_checks.warner(NAME))
    trajs = trainer_checks.screen(trajs, spec, args.outliers, trainer_checks.warner(NAME))
    trainer_checks.check_motion(trajs)
    n_trans = int(sum(t.T for t in trajs))
    choice = _choose_k(args, spec, trajs) if args.phases == 'auto' else None
    model, K, _, transitions, dynamics = _new_model(args, spec, choice and choice['chosen'])
    _check_size(K, n_trans, len(trajs))
    if not args.quiet:
        print(f'{NAME}: fitting {transitions.upper()} K={K} dynamics={dynamics} on '
              f'{len(trajs)} trajectories ({n_trans} transitions) from {len(bags)} bag(s)',
              file=sys.stderr, flush=True)
    t0 = time.monotonic()
    trainer_checks.fit(model, trajs, _progress(args.quiet))
    fit_s = time.monotonic() - t0
    trainer_checks.check_parameters(model)
    from .trainer_phases import PhaseNamingError, name_phases
    try:
        naming = name_phases(model, trajs, spec, args, label_names, NAME)
    except PhaseNamingError as exc:
        raise TrainerError(str(exc)) from None
    names = naming['names']
    _save(args, spec, model, out, per_bag, len(trajs), n_trans, names, transitions, dynamics,
          fit_s, naming, choice)
    print_report(model, spec, trajs, names)
    labelled = [t for t in trajs if t.labels is not None]
    if labelled:
        print_accuracy(model, labelled, K, label_names)
    print(f'wrote {out} (K={K}, {len(trajs)} trajectories, {n_trans} transitions, '
          f'{len(model.monitor_.history)} EM iterations, {fit_s:.1f} s)')
    return 0


def _choose_k(args, spec, trajs) -> dict:
    """K by the --phases-rule over CV of the episodes (the table printed with BIC)."""
    from star_ros.evaluation.choose_k import choose_n_phases, print_choice
    lo, hi = args.phases_range
    if not 1 <= lo <= hi:
        raise TrainerError(f'--phases-range {lo} {hi}: need 1 <= LO <= HI')
    if args.phases_horizon < 1:
        raise TrainerError(f'--phases-horizon must be >= 1, not {args.phases_horizon}')
    _, _, _, transitions, dynamics = _new_model(args, spec, lo)
    if args.phases_restarts < 1:
        raise TrainerError(f'--phases-restarts must be >= 1, not {args.phases_restarts}')
    kw = dict(_model_kw(args, spec, transitions, dynamics), n_restarts=args.phases_restarts)
    if not args.quiet:
        print(f'{NAME}: --phases auto: cross-validating K = {lo}..{hi} over {len(trajs)} '
              f'episodes ({args.cv_folds} folds, {args.phases_restarts} EM starts each)',
              file=sys.stderr, flush=True)
    try:
        choice = choose_n_phases(trajs, range(lo, hi + 1), args.cv_folds, kw,
                                 args.phases_rule, args.phases_horizon)
    except ValueError as exc:
        raise TrainerError(str(exc)) from None
    print_choice(choice)
    return choice


def _check_size(K: int, n_trans: int, n_trajs: int) -> None:
    if n_trans < 2 * K:
        raise TrainerError(f'only {n_trans} transitions in {n_trajs} trajectories: too few '
                           f'for {K} phases')


def _model_kw(args, spec, transitions, dynamics) -> dict:
    """StarModel arguments other than n_phases and the phase names."""
    kw = {k: v for k, v in (('n_restarts', args.restarts), ('max_iter', args.max_iter),
                            ('tol', args.tol)) if v is not None}
    return dict(transitions=transitions, dynamics=dynamics, features=spec.feature_spec(),
                random_state=args.seed, n_threads=args.threads,
                state_names=spec.state_names, action_names=spec.action_names,
                dynamics_groups=spec.model.get('dynamics_groups'),
                sticky=float(spec.model.get('sticky', 0.0)), **kw)


def _new_model(args, spec, K=None):
    """(StarModel, K, phase names, transitions, dynamics) from the options and the spec;
    the names are neutral until the fit is named (trainer_phases)."""
    K = K or (args.phases if args.phases != 'auto' else None) or spec.model.get('n_phases')
    if not K:
        raise TrainerError('number of phases unknown: pass --phases K or --phases auto (or '
                           'set model.n_phases in the task spec)')
    from star_ros.taskspec.checks import MAX_PHASES
    if not 1 <= K <= MAX_PHASES:
        raise TrainerError(f'--phases: must be in [1, {MAX_PHASES}], not {K}')
    dynamics = args.dynamics or spec.model.get('dynamics', 'b_only')
    transitions = 'arhmm' if args.baseline == 'arhmm' else spec.model.get('transitions', 'star')
    names = default_phase_names(K)
    from star_ros.model import StarModel
    model = StarModel(n_phases=K, phase_names=names,
                      **_model_kw(args, spec, transitions, dynamics))
    return model, K, names, transitions, dynamics


def _save(args, spec, model, out, per_bag, n_trajs, n_trans, names, transitions, dynamics,
          fit_s, naming, choice=None):
    from star_ros.model import save_model
    hist = list(model.monitor_.history)
    metadata = {
        'task_spec': spec.to_dict(),
        'task_spec_file': str(Path(args.task).resolve()),
        'phase_names': names,
        'bags': [pb['bag'] for pb in per_bag],
        'episodes_per_bag': per_bag,
        'n_trajectories': n_trajs,
        'n_transitions': n_trans,
        'transitions': transitions,
        'dynamics': dynamics,
        'seed': args.seed,
        'phases_aligned_to_labels': bool(naming and naming['aligned']),
        'phase_naming': naming['rule'] if naming else 'neutral',
        'implausible_phases': naming['implausible'] if naming else [],
        'phase_count_choice': choice,
        'log_likelihood': float(hist[-1]) if hist else None,
        'em_iterations': len(hist),
        'fit_seconds': round(fit_s, 3),
        'created': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'trainer_args': dict(vars(args)),
    }
    save_model(out, model, metadata=json.loads(json.dumps(metadata, default=str)))


def _run_distributed(args, spec, bags, out) -> int:
    """The fit on a Dask cluster: bags shared out to shards on the workers (read there),
    sharded EM (star_ros.training), the same model file.  Labels stay on the workers, so the
    phases keep EM's (time) order and no accuracy is printed."""
    from star_ros.training import fit_sharded
    from star_ros.training.dask_cluster import (connect, make_shards, round_robin,
                                                round_robin_order)
    try:
        client = connect(args.scheduler, args.workers)
    except (RuntimeError, OSError) as exc:
        raise TrainerError(one_line(exc)) from None
    try:
        n_workers = max(1, len(client.scheduler_info()['workers']))
        groups = round_robin([str(Path(b).resolve()) for b in bags], n_workers)
        task = str(Path(args.task).resolve()) if Path(args.task).exists() else args.task
        model, K, names, transitions, dynamics = _new_model(args, spec)
        try:
            shards = make_shards(client, 'bags', [(g, task, args.min_transitions) for g in groups],
                                 model.get_params())
        except Exception as exc:        # a bad bag on a worker: its BagError, one line
            raise TrainerError(one_line(exc)) from None
        from star_ros.training.sharded import call_all
        sizes = call_all(shards, 'sizes')
        n_sources = sum(len(s['sources']) for s in sizes)       # in the order of `bags`
        per_bag = [sizes[j % len(sizes)]['sources'][j // len(sizes)] for j in range(n_sources)]
        trainer_checks.check_non_finite(per_bag, None, args.non_finite,
                                        trainer_checks.warner(NAME))
        # the single-process trainer's trajectory order (bag after bag): the same screen and
        # the same start
        order = round_robin_order([[src['episodes'] for src in s['sources']] for s in sizes])
        shards, order = trainer_checks.screen_shards(
            shards, order, spec, args.outliers, trainer_checks.warner(NAME),
            {str(Path(b).resolve()): str(b) for b in bags})
        sizes = call_all(shards, 'sizes')
        n_trans = sum(s['n_transitions'] for s in sizes)
        n_trajs = sum(s['n_seq'] for s in sizes)
        _check_size(K, n_trans, n_trajs)
        if not args.quiet:
            print(f'{NAME}: fitting {transitions.upper()} K={K} dynamics={dynamics} on '
                  f'{n_trajs} trajectories ({n_trans} transitions) from {len(bags)} bag(s) '
                  f'in {len(shards)} shard(s) on {n_workers} Dask worker(s)',
                  file=sys.stderr, flush=True)
        t0 = time.monotonic()
        fit_sharded(model, shards, callback=_progress(args.quiet), order=order)
        fit_s = time.monotonic() - t0
        trainer_checks.check_parameters(model)
    finally:
        client.close()
    _save(args, spec, model, out, per_bag, n_trajs, n_trans, names, transitions, dynamics,
          fit_s, None)
    print_report(model, spec, None, names)
    print(f'wrote {out} (K={K}, {n_trajs} trajectories, {n_trans} transitions, '
          f'{len(model.monitor_.history)} EM iterations, {fit_s:.1f} s, {len(shards)} shards)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
