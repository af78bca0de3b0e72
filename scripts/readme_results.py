#!/usr/bin/env python3
"""Write the README's results table from a demo run's summary.json (never by hand).

    python scripts/readme_results.py                      # report/summary.json -> README.md
    python scripts/readme_results.py --summary S --readme R [--control-doc D]
    python scripts/readme_results.py --check              # exit 1 if a table is out of date

The table goes between the lines ``<!-- results:begin -->`` and ``<!-- results:end -->`` of the
README; the closed-loop control table (when the run had the control stage) between
``<!-- control:begin -->`` and ``<!-- control:end -->`` of ``docs/control.md`` beside the README
(or of the README itself when there is no such page).
"""
from __future__ import annotations

import argparse
import json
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
    """The closed-loop control table of the first seed (the control study's own format)."""
    from star_ros.demo.control_study import markdown
    control = summary['control']
    rows = [line for line in markdown(control['tables']).splitlines() if line.startswith('|')]
    return '\n'.join([f'Seed {control["seed"]} of the demo run (`make demo`):', ''] + rows)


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
    stale = [str(path) for path in old if new[path] != old[path]]
    if args.check:
        if stale:
            print(f'readme_results: {", ".join(sorted(stale))} not up to date with {args.summary}',
                  file=sys.stderr)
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
