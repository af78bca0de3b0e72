"""PNG figures of the demo report (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

COLORS = {'STAR': 'tab:blue', 'ARHMM': 'tab:red'}


def unit_of(state_name: str) -> str:
    """The unit of a shipped task's state dimension (push: positions; mill: the spec's
    angles, synergy and synergy torque, config/mill.yaml)."""
    if 'torque' in state_name:
        return 'N m'
    if state_name.endswith(('_x', '_y')):
        return 'm'
    return 'rad'


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save_figure(plt, fig, path: Path) -> Path:
    """Lay out, write (110 dpi) and close a figure; returns its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def prediction_error_figure(errors_by_model: dict, names: list[str], path: Path,
                            unit_scale: float = 100.0, unit: str = 'cm') -> Path:
    """Paper Fig. 4: absolute position error vs prediction horizon, mean ± 1 std."""
    plt = pyplot()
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
    return save_figure(plt, fig, path)


def posterior_figure(posteriors: np.ndarray, labels: np.ndarray | None, phase_names, path: Path,
                     title: str, states: np.ndarray | None = None, state_names=None) -> Path:
    """Phase posterior over time (stacked areas), the ground-truth phase as a strip of the
    same colours above it (learned phases are numbered after the labels they match), and
    optionally the state trajectory below."""
    plt = pyplot()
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
    ax.set_ylabel('p(phase | whole episode)')
    ax.legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8)
    if states is not None:
        for i, name in enumerate(state_names):
            axes[2].plot(np.arange(len(states)), states[:, i], label=f'{name} [{unit_of(name)}]')
        axes[2].set_ylabel('state [units in the legend]')
        axes[2].legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8)
    axes[-1].set_xlabel('model step [0.1 s]')
    axes[-1].set_xlim(-0.5, len(steps) - 0.5)
    return save_figure(plt, fig, path)


def horizon_figure(seeds: list[dict], first: dict, path: Path) -> Path:
    """Fig. 4 as the table reports it: box RMS error per horizon, every seed and the median
    (left); one seed's mean ± std next to its 10-90 % quantile band (right)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for model, color in COLORS.items():
        curves = np.array([f['push']['prediction'][model]['box']['rms_cm'] for f in seeds])
        steps = np.arange(curves.shape[1])
        for c in curves:
            axes[0].plot(steps, c, color=color, alpha=0.3, lw=0.8)
        axes[0].plot(steps, np.median(curves, axis=0), color=color, lw=2.2,
                     label=f'{model} (median of {len(seeds)} seeds)')
        e = first['push']['prediction'][model]['box']
        mean, std = np.array(e['mean_cm']), np.array(e['std_cm'])
        q = e['quantiles_cm']
        axes[1].plot(steps, mean, color=color, label=f'{model} mean ± std')
        axes[1].fill_between(steps, mean - std, mean + std, color=color, alpha=0.15)
        axes[1].plot(steps, q['0.5'], color=color, ls='--', label=f'{model} median, 10–90 %')
        axes[1].plot(steps, q['0.1'], color=color, ls=':', lw=0.8)
        axes[1].plot(steps, q['0.9'], color=color, ls=':', lw=0.8)
    axes[0].set_title('box position: RMS error per horizon')
    axes[1].set_title(f'box position, seed {first["seed"]}: spread of the errors')
    for ax in axes:
        ax.set_xlabel('prediction horizon [steps]')
        ax.set_ylabel('error [cm]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return save_figure(plt, fig, path)


def breakaway_figure(seeds: list[dict], path: Path) -> Path:
    """p(stiction -> sliding | s) against the hand lag, one curve per seed, test steps as
    dots; seeds whose curve is flat (``evaluation.is_flat_breakaway``) drawn dashed and named."""
    from .evaluation import is_flat_breakaway
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for k, f in enumerate(seeds):
        b = f['push']['breakaway']
        color = plt.cm.tab10(k % 10)
        flat = is_flat_breakaway(b)
        exits = b.get('exits_from_stiction', {})
        note = (' flat: leaves stiction to ' + ', '.join(f'{n} {c}×' for n, c in exits.items())
                if flat else '')
        ax.plot(b['lag_cm'], b['probability'], '--' if flat else '-', color=color,
                label=f'seed {f["seed"]}{note}')
        ax.plot(b['points_lag_cm'], b['points_probability'], '.', color=color, alpha=0.6)
    ax.set_xlabel('hand lag behind the set-point, desired_x − hand_x [cm]')
    ax.set_ylabel('p(stiction → sliding | s)')
    ax.set_title('STAR breakaway probability (lines: other state dims at their median over the '
                 'stiction steps;\ndots: test steps leaving a Viterbi stiction step)', fontsize=8)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc='upper left', bbox_to_anchor=(1.0, 1.0))
    return save_figure(plt, fig, path)


def convergence_figure(seeds: list[dict], path: Path) -> Path:
    """Log-likelihood per EM iteration of the winning starts (push STAR/ARHMM, mill STAR)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for k, f in enumerate(seeds):
        color = plt.cm.tab10(k)
        for model, ls in (('STAR', '-'), ('ARHMM', '--')):
            h = f['push']['convergence'][model]
            axes[0].plot(np.arange(len(h)), h, ls, color=color, marker='.',
                         label=f'seed {f["seed"]} {model}')
        h = f['mill']['convergence']
        axes[1].plot(np.arange(len(h)), h, color=color, marker='.', label=f'seed {f["seed"]}')
    axes[0].set_title('pushing: EM log-likelihood (winning start)')
    axes[1].set_title('pepper mill: EM log-likelihood (winning start)')
    for ax in axes:
        ax.set_xlabel('EM iteration')
        ax.set_ylabel('training log-likelihood [nats]')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    return save_figure(plt, fig, path)
