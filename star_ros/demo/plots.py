"""PNG figures of the demo report (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

COLORS = {'STAR': 'tab:blue', 'ARHMM': 'tab:red'}


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def prediction_error_figure(errors_by_model: dict, names: list[str], path: Path,
                            unit_scale: float = 100.0, unit: str = 'cm') -> Path:
    """Paper Fig. 4: absolute position error vs prediction horizon, mean ± 1 std."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        for model_name, errs in errors_by_model.items():
            mean, std = errs.mean(name) * unit_scale, errs.std(name) * unit_scale
            steps = np.arange(len(mean))
            ax.plot(steps, mean, color=COLORS.get(model_name), label=model_name)
            ax.fill_between(steps, mean - std, mean + std, color=COLORS.get(model_name), alpha=0.2)
        ax.set_title(f'{name} position')
        ax.set_xlabel('prediction horizon [steps]')
        ax.set_ylabel(f'absolute error [{unit}]')
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def posterior_figure(posteriors: np.ndarray, labels: np.ndarray | None, phase_names, path: Path,
                     title: str, true_names=None, states: np.ndarray | None = None,
                     state_names=None) -> Path:
    """Phase posterior over time (stacked areas) with the ground-truth phase on top."""
    plt = _plt()
    rows = 2 if states is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.8 * rows + 0.6), sharex=True, squeeze=False)
    ax = axes[0][0]
    steps = np.arange(len(posteriors))
    ax.stackplot(steps, np.asarray(posteriors).T, labels=list(phase_names), alpha=0.75,
                 step='mid')
    if labels is not None:
        labels = np.asarray(labels)
        K = max(int(labels.max()) + 1, 1)
        ax.plot(steps[:len(labels)], 1.0 - (labels + 0.5) / K, 'k.', markersize=4,
                label='true phase (top = first)')
    ax.set_ylim(0, 1)
    ax.set_ylabel('p(phase)')
    ax.set_title(title)
    ax.legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8)
    if states is not None:
        ax2 = axes[1][0]
        for i, name in enumerate(state_names):
            ax2.plot(np.arange(len(states)), states[:, i], label=name)
        ax2.set_ylabel('state')
        ax2.legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8)
    axes[-1][0].set_xlabel('model step')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def phase_count_figure(study: list[dict], path: Path) -> Path:
    """The K study: held-out log-likelihood (cross-validated), BIC and segmentation accuracy."""
    plt = _plt()
    ks = [row['n_phases'] for row in study]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    axes[0].plot(ks, [row['cv_loglik'] for row in study], 'o-')
    axes[0].set_title('cross-validated held-out log-lik')
    axes[1].plot(ks, [row['bic'] for row in study], 'o-', color='tab:orange')
    axes[1].set_title('BIC (lower is better)')
    axes[2].bar(ks, [row['accuracy'] for row in study], color='tab:green')
    axes[2].set_ylim(0, 1)
    axes[2].set_title('segmentation accuracy (test)')
    for ax in axes:
        ax.set_xlabel('number of phases K')
        ax.set_xticks(ks)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
