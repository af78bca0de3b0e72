"""``ros2 run star_ros evaluate --model M.npz --spec S.yaml --bags B... [--labels-file F]``

Scores a trained model on held-out rosbag2 bags: the Viterbi segmentation against labels
(the bags' labels topic or a side file keyed by stamp; strict and within ±1 step, under the
one-to-one Hungarian and the many-to-one majority mapping of phases to labels) and the
prediction error by horizon (the model's forecast from the filtered posterior at every step,
given the recorded actions, against holding the last state).  Prints a table; ``--json``
writes the numbers, ``--png`` a figure (needs matplotlib: the [report] extra).  No rclpy.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from .runtime import one_line

NAME = 'evaluate'


class EvaluateError(RuntimeError):
    pass


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='ros2 run star_ros evaluate', description=__doc__.split('\n\n', 1)[1].strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='example: ros2 run star_ros evaluate --model push.npz --spec config/push.yaml '
               '--bags data/push_test/* --png eval.png --json eval.json')
    ap.add_argument('--model', required=True, metavar='MODEL.npz', help='trained model file')
    ap.add_argument('--spec', default=None, metavar='SPEC.yaml',
                    help='task spec the bags are read with (default: the one in the model file)')
    ap.add_argument('--bags', nargs='+', required=True, metavar='BAG',
                    help='held-out rosbag2 bags (a directory of bags is expanded)')
    ap.add_argument('--labels-file', default=None, metavar='FILE',
                    help='ground truth keyed by stamp (CSV stamp_ns,phase or JSON); default: the '
                         'labels topic of the bags, if the spec has one')
    ap.add_argument('--labels-match', choices=['nearest', 'in-force'], default='nearest',
                    help='how a label is matched to a step (see the trainer; default nearest)')
    ap.add_argument('--horizon', type=int, default=10, metavar='H',
                    help='prediction horizon in steps (default 10)')
    ap.add_argument('--dims', default=None, metavar='A,B',
                    help='state dimensions the prediction error is taken over (default: every '
                         'predicted one, i.e. all but the transition-only `observed` group)')
    ap.add_argument('--min-transitions', type=int, default=2, metavar='T',
                    help='ignore trajectories shorter than this (default 2)')
    ap.add_argument('--allow-partial', action='store_true',
                    help='read bags whose storage holds fewer messages than their metadata lists')
    ap.add_argument('--png', default=None, metavar='OUT.png', help='write a figure')
    ap.add_argument('--json', default=None, metavar='OUT.json', help='write the numbers')
    ap.add_argument('--quiet', action='store_true', help='no progress output')
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    from star_ros.entry_points import require_packages
    require_packages('numpy', 'scipy', 'numba', 'rosbags', 'yaml')   # before reading any bag
    try:
        return _run(args)
    except EvaluateError as exc:
        print(f'{NAME}: error: {exc}', file=sys.stderr)
        return 2


def _load(args):
    """(model, spec) of the arguments."""
    from star_ros.model import ModelFileError, load_model
    from star_ros.taskspec import TaskSpecError, load_task_spec
    try:
        model = load_model(args.model)
    except (ModelFileError, OSError) as exc:
        raise EvaluateError(one_line(exc)) from None
    meta = getattr(model, 'metadata_', None) or {}
    try:
        if args.spec:
            spec = load_task_spec(args.spec)
        elif meta.get('task_spec'):
            spec = load_task_spec(meta['task_spec'], source=f'{args.model} (task_spec)')
        else:
            raise EvaluateError(f'{args.model}: no task spec in the model file: pass --spec')
        spec.require_complete()
    except TaskSpecError as exc:
        raise EvaluateError(one_line(exc)) from None
    if spec.state_names != list(model.state_names) or spec.n_action != model.params_.n_action:
        raise EvaluateError(f'{args.spec or args.model}: the spec\'s state '
                            f'{spec.state_names} is not the model\'s {list(model.state_names)}')
    return model, spec


def _dims(args, spec, model) -> list[int]:
    if not args.dims:
        # a transition-only (observed) dimension is not predicted: its forecast is its last
        # value, so it would only add the same number to the model's and hold's errors
        groups = model.dynamics_groups_for(spec.n_state) or []
        observed = {int(i) for g in groups if g.across == 'observed' for i in g.rows}
        return [i for i in range(spec.n_state) if i not in observed]
    names = [d.strip() for d in args.dims.split(',')]
    bad = [d for d in names if d not in spec.state_names]
    if bad:
        raise EvaluateError(f'--dims: {bad[0]!r} is not a state name '
                            f'({", ".join(spec.state_names)})')
    return [spec.state_names.index(d) for d in names]


def _run(args) -> int:
    from star_ros.evaluation.episodes import InputError, read_episodes
    from star_ros.evaluation.scoring import evaluate_model, print_evaluation
    from .trainer import expand_bags
    if args.horizon < 1:
        raise EvaluateError(f'--horizon must be >= 1, not {args.horizon}')
    for out in (args.png, args.json):
        if out and not Path(out).resolve().parent.exists():
            raise EvaluateError(f'{Path(out).parent}: no such directory for {out}')
    model, spec = _load(args)
    dims = _dims(args, spec, model)
    try:
        episodes, _, label_names = read_episodes(expand_bags(args.bags), spec, args, NAME)
    except InputError as exc:
        raise EvaluateError(str(exc)) from None
    res = evaluate_model(model, episodes, horizon=args.horizon, dims=dims,
                         state_names=spec.state_names, phase_names=list(model.phase_names),
                         label_names=label_names)
    res.update(model=str(Path(args.model).resolve()), bags=[str(b) for b in args.bags],
               labels_file=args.labels_file, labels_match=args.labels_match)
    print_evaluation(res)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=_jsonable))
        print(f'wrote {args.json}')
    if args.png:
        from star_ros.evaluation.phases import viterbi_paths
        from star_ros.evaluation.plot import have_matplotlib, plot_evaluation
        if not have_matplotlib():
            print(f'{NAME}: no PNG written: matplotlib is not installed (pip install '
                  f'\'star_ros[report]\')', file=sys.stderr)
        else:
            paths = viterbi_paths(model, episodes)
            plot_evaluation(res, paths, [e.labels for e in episodes], args.png,
                            title=Path(args.model).name)
            print(f'wrote {args.png}')
    return 0


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


if __name__ == '__main__':
    sys.exit(main())
