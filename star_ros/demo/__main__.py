"""``python -m star_ros.demo``: the paper's experiments end to end on the simulator."""
import argparse
import shutil
import sys
from pathlib import Path

from .pipeline import DemoConfig, Progress
from .study import run


def main(argv=None) -> int:
    defaults = DemoConfig()
    parser = argparse.ArgumentParser(
        prog='python -m star_ros.demo',
        description='Simulate -> bags -> train STAR and ARHMM -> evaluate, for every seed -> live '
                    'estimator (first seed) -> report with the median and range over the seeds.')
    parser.add_argument('--out', type=Path, default=Path('report'),
                        help='report directory (must not hold an earlier run; default: report)')
    parser.add_argument('--force', action='store_true',
                        help='replace the report directory if it holds an earlier run')
    parser.add_argument('--quick', action='store_true',
                        help='reduced run (fewer trials and samples), as the test suite does')
    parser.add_argument('--push-train', type=int, help=f'training pushing trials ({defaults.push_train})')
    parser.add_argument('--push-test', type=int, help=f'test pushing trials ({defaults.push_test})')
    parser.add_argument('--mill-episodes', type=int, help=f'pepper-mill episodes ({defaults.mill_episodes})')
    parser.add_argument('--samples', type=int, dest='samples_per_trial',
                        help=f'sampled trajectories per test trial ({defaults.samples_per_trial})')
    parser.add_argument('--restarts', type=int, help=f'EM restarts ({defaults.restarts})')
    parser.add_argument('--seeds', type=int, nargs='+',
                        help=f'seeds of the study ({" ".join(map(str, defaults.seeds))})')
    parser.add_argument('--workers', type=int,
                        help=f'processes running the seeds in parallel ({defaults.workers})')
    parser.add_argument('--mill-test', type=int, help=f'held-out mill episodes ({defaults.mill_test})')
    parser.add_argument('--storage', choices=['sqlite3', 'mcap'], help='bag storage (sqlite3)')
    parser.add_argument('--no-live', dest='live', action='store_false', default=None,
                        help='skip the live estimator part (needs rclpy; runs for the first seed)')
    parser.add_argument('--no-control', dest='control', action='store_false', default=None,
                        help='skip the closed-loop control study (STAR-MPC vs ARHMM-MPC vs scripted)')
    parser.add_argument('--no-robots', dest='robots', action='store_false', default=None,
                        help='skip the Fetch study (a robot written by others, MuJoCo)')
    parser.add_argument('--report-only', action='store_true',
                        help='rewrite report.md, the plots and summary.json of the finished run '
                             'in --out from its seeds/*/figures.json (no experiment rerun)')
    args = parser.parse_args(argv)
    if args.seeds is not None:
        if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
            parser.error(f'--seeds: distinct non-negative integers, not {args.seeds}')
        args.seeds = tuple(args.seeds)
    if args.workers is not None and args.workers < 1:
        parser.error(f'--workers: at least 1, not {args.workers}')
    overrides = {k: v for k, v in vars(args).items()
                 if k not in ('out', 'quick', 'force', 'report_only') and v is not None}
    cfg = DemoConfig.quick(**overrides) if args.quick else DemoConfig(**overrides)
    if args.report_only:
        from .study import rewrite_report
        rewrite_report(args.out, Progress(), cfg)
        return 0
    if args.out.exists() and any(args.out.iterdir()):
        if not args.force:
            parser.error(f'{args.out} is not empty: choose another --out, or pass --force')
        if not (args.out / 'report.md').exists() and not (args.out / 'seeds').exists():
            parser.error(f'{args.out} does not look like a star_ros report; not removing it')
        shutil.rmtree(args.out)
    run(args.out, cfg, Progress())
    return 0


if __name__ == '__main__':
    sys.exit(main())
