"""A fitted model on held-out episodes: segmentation against labels and prediction error by
horizon (the mixture forecast from the filtered posterior at every step, against holding
the last state), as one JSON-ready dict.
"""
from __future__ import annotations

import sys
from typing import Sequence

import numpy as np

from star_ros.model.forecast import forecast_every_step
from star_ros.model.scores import segmentation_scores

from .phases import viterbi_paths

__all__ = ['evaluate_model', 'prediction_errors_by_horizon', 'print_evaluation']


def prediction_errors_by_horizon(model, episodes, horizon: int, dims: Sequence[int],
                                 state_names: Sequence[str]) -> dict:
    """RMS error at horizons 1..H of the forecast from every step of every episode (starts
    with a full horizon), over the state dimensions ``dims``: the Euclidean error of those
    dimensions (``rmse``), per dimension (``per_state``), and the same for the forecast
    "the state stays where it is" (``rmse_hold``)."""
    errs, hold = [], []
    for ep in episodes:
        states = np.asarray(ep.states, dtype=float)
        starts, means = forecast_every_step(model, states, ep.actions, horizon)
        for i, t in enumerate(starts):
            truth = states[t + 1:t + 1 + horizon][:, dims]
            errs.append(means[i][:, dims] - truth)
            hold.append(states[t][dims][None] - truth)
    if not errs:
        return {'horizon': list(range(1, horizon + 1)), 'n_forecasts': 0, 'rmse': None,
                'rmse_hold': None, 'per_state': {}}
    E, Hd = np.stack(errs), np.stack(hold)            # (N, H, d)
    return {'horizon': list(range(1, horizon + 1)), 'n_forecasts': int(E.shape[0]),
            'states': [state_names[i] for i in dims],
            'rmse': np.sqrt((E ** 2).sum(-1).mean(0)).tolist(),
            'rmse_hold': np.sqrt((Hd ** 2).sum(-1).mean(0)).tolist(),
            'per_state': {state_names[i]: np.sqrt((E[:, :, j] ** 2).mean(0)).tolist()
                          for j, i in enumerate(dims)}}


def evaluate_model(model, episodes, *, horizon: int = 10, dims: Sequence[int] | None = None,
                   state_names: Sequence[str], phase_names: Sequence[str],
                   label_names: Sequence[str] = ()) -> dict:
    """Segmentation (episodes with ``labels``; -1 = unlabelled) and prediction errors."""
    dims = list(range(len(state_names))) if dims is None else list(dims)
    paths = viterbi_paths(model, episodes)
    out = {'n_episodes': len(episodes), 'n_transitions': int(sum(len(ep.actions) for ep in episodes)),
           'phase_names': list(phase_names), 'label_names': list(label_names)}
    lab = [(ep.labels, p) for ep, p in zip(episodes, paths) if ep.labels is not None]
    if lab:
        out['segmentation'] = segmentation_scores([t for t, _ in lab], [p for _, p in lab],
                                                  model.n_phases, len(label_names) or None)
    out['prediction'] = prediction_errors_by_horizon(model, episodes, horizon, dims, state_names)
    out['occupancy_viterbi'] = (np.bincount(np.concatenate(paths), minlength=model.n_phases)
                                / max(sum(p.size for p in paths), 1)).tolist()
    return out


def print_evaluation(res: dict, file=None) -> None:
    file = file or sys.stdout
    print(f'evaluated on {res["n_episodes"]} episode(s), {res["n_transitions"]} transitions',
          file=file)
    seg = res.get('segmentation')
    if seg:
        names, labels = res['phase_names'], res['label_names']
        print(f'  segmentation against labels ({seg["labelled_steps"]} of {seg["steps"]} steps '
              f'labelled):', file=file)
        for key, title in (('one_to_one', 'one-to-one (Hungarian)'),
                           ('many_to_one', 'many-to-one (majority)')):
            s = seg[key]
            mapped = ', '.join(f'{names[k]}->'
                               f'{(labels[j] if j < len(labels) else j) if j >= 0 else "unmatched"}'
                               for k, j in enumerate(s['mapping']))
            print(f'    {title:>24}: strict {s["strict"]:.3f}, ±1 step {s["tolerant"]:.3f} '
                  f'({mapped})', file=file)
    else:
        print('  segmentation: no labels (give --labels-file or bags with the labels topic)',
              file=file)
    pred = res['prediction']
    if pred['n_forecasts']:
        print(f'  prediction error by horizon (RMS over {", ".join(pred["states"])}; '
              f'{pred["n_forecasts"]} forecasts):', file=file)
        print('    horizon ' + ' '.join(f'{h:>9d}' for h in pred['horizon']), file=file)
        print('    model   ' + ' '.join(f'{v:9.4g}' for v in pred['rmse']), file=file)
        print('    hold    ' + ' '.join(f'{v:9.4g}' for v in pred['rmse_hold']), file=file)
    else:
        print(f'  prediction: no episode has {len(pred["horizon"])} transitions', file=file)
