"""The table of run.sh: per seed, K chosen (every rule's choice beside it), held-out
segmentation and the cube's forecast error, STAR and the ARHMM at the same K.

    python summary.py OUT
"""
import json
import sys
from pathlib import Path

from star_ros.model import load_model

out = Path(sys.argv[1])
print('| seed | K chosen (true 2) | every rule | model | strict / ±1 (one-to-one) | '
      'cube RMS of the mean forecast 1 / 5 / 10 steps (mm) | holding the last state, 10 steps (mm) |')
print('|---|---|---|---|---|---|---|')
for d in sorted(out.glob('seed_*'), key=lambda p: int(p.name.split('_')[1])):
    choice = load_model(d / 'star.npz').metadata_['phase_count_choice']
    rules = ', '.join(f'{r} {k}' for r, k in choice['by_rule'].items())
    for m in ('star', 'arhmm'):
        e = json.loads((d / f'eval_{m}.json').read_text())
        seg, rmse = e['segmentation']['one_to_one'], e['prediction']['rmse']
        hold = e['prediction']['rmse_hold'][-1]
        print(f'| {d.name.split("_")[1]} | {choice["chosen"]} | {rules} | {m.upper()} | '
              f'{seg["strict"]:.3f} / {seg["tolerant"]:.3f} | {1e3 * rmse[0]:.2f} / '
              f'{1e3 * rmse[4]:.2f} / {1e3 * rmse[9]:.2f} | {1e3 * hold:.2f} |')
