"""The evaluation as a PNG (matplotlib: the ``report`` extra): prediction error by horizon
and, with labels, the phase paths of the first episodes against the labels."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ['have_matplotlib', 'plot_evaluation']


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def plot_evaluation(res: dict, paths, labels, out: str | Path, title: str = '') -> None:
    """Write the figure; ``paths`` / ``labels``: per-episode Viterbi paths and labels (or
    None) of the episodes to draw (the first few)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    shown = list(zip(paths, labels))[:3]
    fig, axes = plt.subplots(1 + len(shown), 1, figsize=(8, 3 + 1.6 * len(shown)),
                             gridspec_kw={'height_ratios': [3] + [1] * len(shown)})
    axes = np.atleast_1d(axes)
    pred = res['prediction']
    ax = axes[0]
    if pred['n_forecasts']:
        ax.plot(pred['horizon'], pred['rmse'], 'o-', label='model (mixture forecast)')
        ax.plot(pred['horizon'], pred['rmse_hold'], 's--', label='hold the last state')
        ax.set_xlabel('horizon (steps)')
        dims = pred['states']
        ax.set_ylabel('RMS error, state units\n(' + (', '.join(dims) if len(dims) <= 3
                                                    else f'{len(dims)} state dims') + ')')
        ax.legend()
    seg = res.get('segmentation')
    ax.set_title(title + (f'  segmentation strict {seg["one_to_one"]["strict"]:.3f}, '
                          f'±1 {seg["one_to_one"]["tolerant"]:.3f}' if seg else ''))
    names = res['phase_names']
    for ax, (path, lab) in zip(axes[1:], shown):
        ax.step(np.arange(len(path)), path, where='post', label='learned phase')
        if lab is not None:
            mapping = np.asarray(seg['one_to_one']['mapping']) if seg else None
            inv = {int(j): k for k, j in enumerate(mapping)} if mapping is not None else {}
            ax.step(np.arange(len(lab)), [inv.get(int(v), np.nan) for v in lab], where='post',
                    linestyle='--', label='label (as its matched phase)')
        ax.set_yticks(range(len(names)), names)
        ax.set_xlabel('step')
        ax.legend(loc='upper right', fontsize='small')
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
