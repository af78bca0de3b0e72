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
                     title: str, states: np.ndarray | None = None, state_names=None) -> Path:
    """Phase posterior over time (stacked areas), the ground-truth phase as a strip of the
    same colours above it (learned phases are numbered after the labels they match), and
    optionally the state trajectory below."""
    plt = _plt()
    from matplotlib.colors import ListedColormap
    posteriors = np.asarray(posteriors)
    K = posteriors.shape[1]
    colors = [plt.cm.tab10(k) for k in range(max(K, 1))]
    heights = [0.35, 2.4] + ([2.4] if states is not None else [])
    fig, axes = plt.subplots(len(heights), 1, figsize=(9, 0.9 + sum(heights)), sharex=True,
                             gridspec_kw={'height_ratios': heights})
    truth_ax, ax = axes[0], axes[1]
    steps = np.arange(len(posteriors))
    if labels is not None:
        labels = np.asarray(labels)[:len(steps)]
        n_colors = max(K, int(labels.max()) + 1)
        cmap = ListedColormap([plt.cm.tab10(k) for k in range(n_colors)])
        truth_ax.pcolormesh(np.arange(len(labels) + 1) - 0.5, [0, 1], labels[None, :],
                            cmap=cmap, vmin=-0.5, vmax=n_colors - 0.5)
    truth_ax.set_yticks([])
    truth_ax.set_ylabel('truth', rotation=0, ha='right', va='center')
    truth_ax.set_title(title)
    ax.stackplot(steps, posteriors.T, labels=list(phase_names), colors=colors, alpha=0.8,
                 step='mid')
    ax.set_ylim(0, 1)
    ax.set_ylabel('p(phase)')
    ax.legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8)
    if states is not None:
        for i, name in enumerate(state_names):
            axes[2].plot(np.arange(len(states)), states[:, i], label=name)
        axes[2].set_ylabel('state')
        axes[2].legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8)
    axes[-1].set_xlabel('model step')
    axes[-1].set_xlim(-0.5, len(steps) - 0.5)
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
