#!/usr/bin/env python3
"""Write the README's results table from a demo run's summary.json (never by hand).

    python scripts/readme_results.py                      # report/summary.json -> README.md
    python scripts/readme_results.py --summary S --readme R [--control-doc D]
    python scripts/readme_results.py --check              # exit 1 if a table is out of date

The table goes between the lines ``<!-- results:begin -->`` and ``<!-- results:end -->`` of the
README; the closed-loop control table (when the run had the control stage, pooled over its
seeds) between ``<!-- control:begin -->`` and ``<!-- control:end -->`` of ``docs/control.md``
beside the README (or of the README itself when there is no such page).

``--check`` accepts a run from another machine: the text must be the same and every number
the same within its row's tolerance (``TOLERANCE``: the largest difference measured between
BLAS kernels, CPU instruction sets and thread counts, docs/study.md "Reproducibility"); rows without
a tolerance must match to the digit.  ``--exact`` drops the tolerances.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

BEGIN, END = '<!-- results:begin -->', '<!-- results:end -->'
CONTROL_BEGIN, CONTROL_END = '<!-- control:begin -->', '<!-- control:end -->'


def _range(h: dict, digits: int, scale: float = 1.0, unit: str = '') -> str:
    f = (lambda v: f'{scale * v:.{digits}f}')   # noqa: E731
    return f'{f(h["median"])}{unit} [{f(h["min"])}–{f(h["max"])}]'


def _values(h: dict) -> str:
    return ', '.join(f'{v:.0f}' for v in h['values'])


def table(summary: dict) -> str:
    h = summary['headline']
    cfg = summary['config']
    n = len(summary['seeds'])
    rows = [
        ('pushing: end-of-trajectory RMS error of the box position (cm)',
         _range(h['push_box_end_rms_star_cm'], 2), _range(h['push_box_end_rms_arhmm_cm'], 2),
         '3.85 vs 11.19'),
        ('pushing: box RMS ratio STAR / ARHMM, shipped features', _range(h['push_box_ratio'], 2),
         '', '0.34'),
        ('pushing: the same with the paper\'s features only (no box − hand distance)',
         _range(h['push_box_ratio_paper_features'], 2), '', '0.34'),
        ('pushing: hand RMS ratio STAR / ARHMM', _range(h['push_hand_ratio'], 2), '', ''),
        ('pushing: test steps given the same Viterbi phase by STAR with the paper\'s and with the '
         'shipped features', _range(h['push_viterbi_same_paper_features'], 1, 100, ' %'), '', ''),
        ('pushing: test segmentation vs simulator ground truth, strict',
         _range(h['push_seg_star_test'], 3), _range(h['push_seg_arhmm_test'], 3), '"equally well"'),
        ('pushing: the same with a ±1-step boundary tolerance',
         _range(h['push_seg_star_test_tolerant'], 3), _range(h['push_seg_arhmm_test_tolerant'], 3), ''),
        ('pushing: K by the one-SE rule over CV folds, per seed (by BIC)',
         f'{_values(h["push_k_one_se"])} ({_values(h["push_k_bic"])})', '', '3'),
        ('pepper mill, held-out episodes: turned samples in the firm-grasp phase, Viterbi',
         _range(h['mill_share_viterbi_held_out'], 1, 100, ' %'), '', '91 %'),
        ('pepper mill, held-out: the same with the phase predicted one step ahead',
         _range(h['mill_share_predicted_held_out'], 1, 100, ' %'), '', ''),
        ('pepper mill, held-out: the same without the absolute wrist yaw among the features',
         _range(h['mill_share_predicted_held_out_no_yaw'], 1, 100, ' %'), '', ''),
        ('pepper mill, held-out: segmentation strict / ±1 step',
         f'{_range(h["mill_seg_held_out"], 2)} / {_range(h["mill_seg_held_out_tolerant"], 2)}', '', ''),
        (f'pepper mill: EM starts (of {cfg["restarts"]}) ending in a split grasp, per seed (with '
         'the remedy: K = 4 start, merge)', f'{_values(h["mill_split_starts"])} '
         f'({_values(h["mill_split_starts_remedy"])})', '', ''),
    ]
    if 'live' in summary:
        live = summary['live']
        rows.append((f'live (seed {live["seed"]}): `estimator` node vs offline filter on the '
                     'recorded held-out episode',
                     f'max difference {live["max_abs_diff_to_offline"]:.1e}; online accuracy '
                     f'{live["online_accuracy"]:.2f}', '', ''))
    lines = [f'Median [min–max] over {n} seeds ({", ".join(map(str, summary["seeds"]))}); '
             f'{cfg["push_train"]} + {cfg["push_test"]} pushing trials, {cfg["mill_episodes"]} '
             f'training + {cfg["mill_test"]} held-out mill episodes per seed.', '',
             '| experiment | STAR | ARHMM | paper |', '|---|---|---|---|']
    lines += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows]
    return '\n'.join(lines)


def control_table(summary: dict) -> str:
    """The closed-loop control study pooled over the run's seeds, with the paired tests."""
    from star_ros.demo.report_control import paired_lines, pooled_table
    control = summary['control']
    first = next(iter(control.values()))
    sizes = ', '.join(f'{p["episodes_per_seed"]} {task}' for task, p in control.items())
    head = (f'Pooled over {len(first["seeds"])} seeds ({", ".join(map(str, first["seeds"]))}) '
            f'of the demo run (`make demo`), {sizes} episodes per seed:')
    return '\n'.join([head, ''] + pooled_table(control, timing=False) + [''] +
                     paired_lines(control))


# row (the start of its first cell) -> largest difference allowed per number: what changed
# between OpenBLAS's Haswell and Sandybridge kernels on seeds 0, 1, 3 (scripts/mill_figures.py;
# docs/study.md "Reproducibility"); every other row must match to the digit
TOLERANCE: dict[str, float] = {
    'pepper mill, held-out episodes: turned samples in the firm-grasp phase, Viterbi': 2.0,
    'pepper mill, held-out: the same with the phase predicted one step ahead': 2.0,
    'pepper mill: EM starts': 1.0,
}

NUMBER = re.compile(r'-?\d+(?:\.\d+)?(?:e[-+]?\d+)?')


def _row_tolerance(line: str) -> float:
    cell = line.strip('|').split('|')[0].strip()
    return max([t for key, t in TOLERANCE.items() if cell.startswith(key)], default=0.0)


def same_within_tolerance(old: str, new: str, exact: bool = False) -> list[str]:
    """The lines of two tables that differ in text, or in a number beyond the row's tolerance."""
    a, b = old.splitlines(), new.splitlines()
    if len(a) != len(b):
        return [f'{len(a)} lines in the README, {len(b)} from the summary']
    bad = []
    for x, y in zip(a, b):
        if NUMBER.sub('#', x) != NUMBER.sub('#', y):
            bad.append(f'text differs: {x!r} vs {y!r}')
            continue
        tol = 0.0 if exact else _row_tolerance(x)
        if any(abs(float(u) - float(v)) > tol + 1e-12
               for u, v in zip(NUMBER.findall(x), NUMBER.findall(y))):
            bad.append(f'beyond the tolerance {tol:g}: {x!r} vs {y!r}')
    return bad


def _block(readme: str, begin: str, end: str) -> str:
    return readme.split(begin, 1)[1].split(end, 1)[0].strip('\n') if begin in readme else ''


def check(readme: str, control_doc: str, summary: dict, exact: bool = False) -> list[str]:
    """What in the README's results table and the control page's table the summary does not
    support."""
    bad = same_within_tolerance(_block(readme, BEGIN, END), table(summary), exact)
    if 'control' in summary:
        bad += same_within_tolerance(_block(control_doc, CONTROL_BEGIN, CONTROL_END),
                                     control_table(summary), exact)
    return bad


def _replace(readme: str, begin: str, end: str, body: str, name: str = 'the README') -> str:
    if begin not in readme or end not in readme:
        raise SystemExit(f'readme_results: no {begin} ... {end} block in {name}')
    head, rest = readme.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f'{head}{begin}\n{body}\n{end}{tail}'


def updated(texts: dict[Path, str], readme: Path, control_doc: Path, summary: dict) -> dict:
    """The files' texts with the results table in ``readme`` and the control table (if the run
    had one) in ``control_doc`` (which may be the README)."""
    new = dict(texts)
    new[readme] = _replace(new[readme], BEGIN, END, table(summary), str(readme))
    if 'control' in summary:
        new[control_doc] = _replace(new[control_doc], CONTROL_BEGIN, CONTROL_END,
                                    control_table(summary), str(control_doc))
    return new


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--summary', type=Path, default=Path('report/summary.json'))
    parser.add_argument('--readme', type=Path, default=Path('README.md'))
    parser.add_argument('--control-doc', type=Path, default=None,
                        help='page of the control table (default: docs/control.md beside the '
                             'README, else the README)')
    parser.add_argument('--check', action='store_true', help='only check that the README is current')
    parser.add_argument('--exact', action='store_true', help='--check without the tolerances')
    args = parser.parse_args(argv)
    try:
        summary = json.loads(args.summary.read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f'readme_results: {args.summary}: cannot read the summary ({exc})')
    if 'headline' not in summary:
        raise SystemExit(f'readme_results: {args.summary}: no "headline" figures (an older demo?)')
    control_doc = args.control_doc or args.readme.parent / 'docs' / 'control.md'
    if not control_doc.exists() and args.control_doc is None:
        control_doc = args.readme
    old = {path: path.read_text() for path in {args.readme, control_doc}}
    new = updated(old, args.readme, control_doc, summary)
    if args.check:
        bad = check(old[args.readme], old[control_doc], summary, args.exact)
        if bad:
            print(f'readme_results: {", ".join(sorted(map(str, old)))} not up to date with '
                  f'{args.summary}:', *bad, sep='\n  ', file=sys.stderr)
            return 1
        return 0
    for path in old:
        if new[path] != old[path]:
            path.write_text(new[path])
    print(table(summary))
    if 'control' in summary:
        print(control_table(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
