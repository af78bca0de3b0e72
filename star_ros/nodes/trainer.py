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

import numpy as np

from .runtime import default_phase_names, one_line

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
    ap.add_argument('--phases', type=int, default=None, metavar='K',
                    help='number of phases (default: the spec\'s model.n_phases)')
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
                    help='names of the phases (default: the spec\'s model.phase_names)')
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
    ap.add_argument('--quiet', action='store_true', help='no progress output')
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


def report(model, spec, trajs, phase_names, file=None) -> dict:
    """Per-phase B, largest transition weights and phase occupancy; returns the numbers.
    ``trajs`` None (a distributed fit: the data stayed on the workers): the occupancy of
    the training summary."""
    from star_ros.model.describe import transition_drivers
    file = file or sys.stdout
    p = model.params_
    B = np.asarray(p.B)
    K = B.shape[0]
    if trajs is None:
        occ = np.asarray(model.training_summary_['phase_occupancy'])
    else:
        occ = np.concatenate(model.predict_proba(list(trajs))).sum(0)
    occ = occ / occ.sum()
    out = {'phases': []}
    print(f'\nlearned {K} phases ({p.kind}, features {", ".join(map(str, spec.features))}):',
          file=file)
    for k in range(K):
        print(f'  phase {k} {phase_names[k]!r}: occupancy {occ[k]:.1%}', file=file)
        print('    B (rows: state, cols: ' + ', '.join(spec.action_names) + ')', file=file)
        for i, s in enumerate(spec.state_names):
            print(f'      {s:>18}: ' + ' '.join(f'{v:+9.4f}' for v in B[k, i]), file=file)
        out['phases'].append({'name': phase_names[k], 'occupancy': float(occ[k]),
                              'B': B[k].tolist()})
    if p.transitions.state_dependent:
        rows = transition_drivers(p, list(model.feature_spec_.names), top=3)
        print('  largest transition weights (i -> j: feature weight, relative to staying, on '
              'standardized features):', file=file)
        for row in rows[:max(3, K)]:
            print(f'    {phase_names[row["from"]]} -> {phase_names[row["to"]]}: '
                  + ', '.join(f'{f} {v:+.3f}' for f, v in row['features']), file=file)
        out['transition_weights'] = [{'from': phase_names[r['from']], 'to': phase_names[r['to']],
                                      'weights': dict(r['features'])} for r in rows]
    else:
        print('  transition matrix P:', file=file)
        for i in range(K):
            print('    ' + ' '.join(f'{v:.3f}' for v in p.P[i]), file=file)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except TrainerError as exc:
        print(f'{NAME}: error: {exc}', file=sys.stderr)
        return 2


def _run(args) -> int:
    from star_ros.taskspec import TaskSpecError, load_task_spec
    try:
        spec = load_task_spec(args.task)
        spec.require_complete()
    except TaskSpecError as exc:
        raise TrainerError(one_line(exc)) from None
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        raise TrainerError(f'{out.parent}: no such directory for --out')
    bags = expand_bags(args.bags)
    if args.scheduler or args.workers:
        return _run_distributed(args, spec, bags, out)
    trajs, per_bag = _read_bags(args, spec, bags)
    n_trans = int(sum(t.T for t in trajs))
    model, K, names, transitions, dynamics = _new_model(args, spec)
    _check_size(K, n_trans, len(trajs))
    if not args.quiet:
        print(f'{NAME}: fitting {transitions.upper()} K={K} dynamics={dynamics} on '
              f'{len(trajs)} trajectories ({n_trans} transitions) from {len(bags)} bag(s)',
              file=sys.stderr, flush=True)
    t0 = time.monotonic()
    model.fit(trajs, callback=_progress(args.quiet))
    fit_s = time.monotonic() - t0
    labelled = [t for t in trajs if t.labels is not None]
    aligned = False
    if labelled and not args.no_align_labels:
        aligned = _align_to_labels(model, labelled, names)
    _save(args, spec, model, out, per_bag, len(trajs), n_trans, names, transitions, dynamics,
          fit_s, aligned)
    report(model, spec, trajs, names)
    if aligned:
        print('  (phases ordered to best match the labels: phase i = label i)')
    if labelled:
        _print_accuracy(model, labelled, K)
    print(f'wrote {out} (K={K}, {len(trajs)} trajectories, {n_trans} transitions, '
          f'{len(model.monitor_.history)} EM iterations, {fit_s:.1f} s)')
    return 0


def _read_bags(args, spec, bags) -> tuple[list, list[dict]]:
    """(trajectories, per-bag summary for the model file); one progress line per bag."""
    from star_ros import bags as bagstore
    from star_ros.assembler import load_bag
    trajs, per_bag = [], []
    for b in bags:
        try:
            res = load_bag(b, spec, min_transitions=args.min_transitions,
                           allow_partial=args.allow_partial)
        except bagstore.BagError as exc:
            raise TrainerError(one_line(exc)) from None
        trajs.extend(res.episodes)
        per_bag.append({'bag': str(Path(b).resolve()), 'episodes': len(res.episodes),
                        'transitions': int(sum(e.T for e in res.episodes)),
                        'dropped_steps': res.stats['dropped_steps'],
                        'skipped_messages': res.stats['skipped_messages']})
        if not args.quiet:
            skipped = sum(res.stats['skipped_messages'].values()) + \
                sum(res.stats['dropped_steps'].values())
            print(f'{NAME}: {b}: {len(res.episodes)} episode(s), '
                  f'{per_bag[-1]["transitions"]} transitions'
                  + (f', {skipped} skipped ({res.stats["dropped_steps"]} '
                     f'{res.stats["skipped_messages"]})' if skipped else ''),
                  file=sys.stderr, flush=True)
    return trajs, per_bag


def _align_to_labels(model, labelled, names) -> bool:
    """Reorder the fitted phases to best match the labels; whether it was done."""
    from star_ros.model.selection import phase_order_from_labels
    try:
        order = phase_order_from_labels(model, labelled)
    except ValueError as exc:  # negative labels
        print(f'{NAME}: warning: phases not aligned to the labels ({exc})', file=sys.stderr)
        return False
    if order is None:
        return False
    # phase i becomes label i, so the spec's names (label names) apply as given
    model.permute_phases(order, phase_names=names)
    return True


def _print_accuracy(model, labelled, K) -> None:
    from star_ros.model.selection import segmentation_accuracy
    true = np.concatenate([t.labels for t in labelled])
    pred = np.concatenate([np.asarray(model.predict(t)) for t in labelled])
    acc, _ = segmentation_accuracy(true, pred, K)
    print(f'  segmentation accuracy vs labels: {acc:.1%} ({len(labelled)} labelled '
          f'trajectories)')


def _check_size(K: int, n_trans: int, n_trajs: int) -> None:
    if n_trans < 2 * K:
        raise TrainerError(f'only {n_trans} transitions in {n_trajs} trajectories: too few '
                           f'for {K} phases')


def _new_model(args, spec):
    """(StarModel, K, phase names, transitions, dynamics) from the options and the spec."""
    K = args.phases or spec.model.get('n_phases')
    if not K:
        raise TrainerError('number of phases unknown: pass --phases K (or set model.n_phases '
                           'in the task spec)')
    dynamics = args.dynamics or spec.model.get('dynamics', 'b_only')
    transitions = 'arhmm' if args.baseline == 'arhmm' else spec.model.get('transitions', 'star')
    names = default_phase_names(
        K, args.phase_names and [s.strip() for s in args.phase_names.split(',')],
        spec.phase_names)
    from star_ros.model import StarModel
    kw = {k: v for k, v in (('n_restarts', args.restarts), ('max_iter', args.max_iter),
                            ('tol', args.tol)) if v is not None}
    model = StarModel(n_phases=K, transitions=transitions, dynamics=dynamics,
                      features=spec.feature_spec(), random_state=args.seed,
                      state_names=spec.state_names, action_names=spec.action_names,
                      phase_names=names, **kw)
    return model, K, names, transitions, dynamics


def _save(args, spec, model, out, per_bag, n_trajs, n_trans, names, transitions, dynamics,
          fit_s, aligned):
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
        'phases_aligned_to_labels': aligned,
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
    from star_ros.training.dask_cluster import connect, make_shards
    try:
        client = connect(args.scheduler, args.workers)
    except (RuntimeError, OSError) as exc:
        raise TrainerError(one_line(exc)) from None
    try:
        n_workers = max(1, len(client.scheduler_info()['workers']))
        groups = [[str(Path(b).resolve()) for b in bags[i::n_workers]]
                  for i in range(min(n_workers, len(bags)))]
        task = str(Path(args.task).resolve()) if Path(args.task).exists() else args.task
        model, K, names, transitions, dynamics = _new_model(args, spec)
        try:
            shards = make_shards(client, 'bags', [(g, task, args.min_transitions) for g in groups],
                                 model.get_params())
        except Exception as exc:        # a bad bag on a worker: its BagError, one line
            raise TrainerError(one_line(exc)) from None
        from star_ros.training.sharded import call_all
        sizes = call_all(shards, 'sizes')
        per_bag = [src for s in sizes for src in s['sources']]
        n_trans = sum(s['n_transitions'] for s in sizes)
        n_trajs = sum(s['n_seq'] for s in sizes)
        _check_size(K, n_trans, n_trajs)
        if not args.quiet:
            print(f'{NAME}: fitting {transitions.upper()} K={K} dynamics={dynamics} on '
                  f'{n_trajs} trajectories ({n_trans} transitions) from {len(bags)} bag(s) '
                  f'in {len(shards)} shard(s) on {n_workers} Dask worker(s)',
                  file=sys.stderr, flush=True)
        t0 = time.monotonic()
        fit_sharded(model, shards, callback=_progress(args.quiet))
        fit_s = time.monotonic() - t0
    finally:
        client.close()
    _save(args, spec, model, out, per_bag, n_trajs, n_trans, names, transitions, dynamics,
          fit_s, False)
    report(model, spec, None, names)
    print(f'wrote {out} (K={K}, {n_trajs} trajectories, {n_trans} transitions, '
          f'{len(model.monitor_.history)} EM iterations, {fit_s:.1f} s, {len(shards)} shards)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
