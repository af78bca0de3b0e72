"""The report's figures over all seeds: the number of phases and the EM restarts."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .plots import COLORS, pyplot, save_figure


def _seed_offsets(n: int, width: float = 0.5) -> np.ndarray:
    return (np.arange(n) - (n - 1) / 2) * (width / max(1, n))


def phase_count_figure(seeds: list[dict], path: Path) -> Path:
    """The K study of every seed: the CV shortfall to the best K with its SE (the one-SE
    rule's quantities; the chosen K ringed), BIC relative to the seed's lowest, the test
    segmentation scored one-to-one and many-to-one, and how often each rule chose each K."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.2))
    ks = [r['n_phases'] for r in seeds[0]['push']['phase_count']['rows']]
    off = _seed_offsets(len(seeds))
    ax = axes[0, 0]
    for i, f in enumerate(seeds):
        pc = f['push']['phase_count']
        color = plt.cm.tab10(i % 10)
        x = np.array(ks) + off[i]
        d = [r['cv_shortfall'] for r in pc['rows']]
        se = [r['cv_shortfall_se'] for r in pc['rows']]
        ax.errorbar(x, d, yerr=se, fmt='o-', ms=3, lw=0.8, capsize=2, color=color,
                    label=f'seed {f["seed"]}')
        c = ks.index(pc['chosen'])
        ax.plot(x[c], d[c], 'o', ms=9, mfc='none', color=color)
    ax.set_yscale('symlog', linthresh=0.02)
    ax.set_ylabel('CV shortfall to the best K\n[nats per transition] ± 1 SE (folds)')
    ax.set_title('one-SE rule: smallest K with shortfall ≤ SE (ringed)', fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    ax = axes[0, 1]
    for i, f in enumerate(seeds):
        rows = f['push']['phase_count']['rows']
        bic = np.array([r['bic'] for r in rows])
        ax.plot(np.array(ks) + off[i], bic - bic.min(), 'o-', ms=3, lw=0.8,
                color=plt.cm.tab10(i % 10))
    ax.set_yscale('symlog', linthresh=10)
    ax.set_ylabel('BIC − the seed\'s lowest [nats]')
    ax.set_title('BIC (lower is better), one line per seed', fontsize=9)
    _segmentation_panel(axes[1, 0], seeds, ks)
    _choice_panel(axes[1, 1], seeds, ks)
    for ax in axes.flat:
        ax.set_xlabel('number of phases K')
        ax.set_xticks(ks)
        ax.grid(alpha=0.3)
    return save_figure(plt, fig, path)


def _segmentation_panel(ax, seeds, ks) -> None:
    for key, label, color, dx in (('accuracy', 'one-to-one', 'tab:green', -0.12),
                                  ('accuracy_many_to_one', 'many-to-one', 'tab:purple', 0.12)):
        acc = np.array([[r.get(key, np.nan) for r in f['push']['phase_count']['rows']]
                        for f in seeds])
        med = np.nanmedian(acc, axis=0)
        ax.errorbar(np.array(ks) + dx, med,
                    yerr=[med - np.nanmin(acc, axis=0), np.nanmax(acc, axis=0) - med],
                    fmt='s', color=color, capsize=3, label=f'{label}: median [min–max]')
    ax.set_ylim(0, 1.02)
    ax.set_ylabel('test segmentation accuracy\n[share of steps]')
    ax.set_title(f'STAR test segmentation vs ground truth, {len(seeds)} seeds', fontsize=9)
    ax.legend(fontsize=7, loc='lower right')


def _choice_panel(ax, seeds, ks) -> None:
    rules = (('chosen', 'one-SE rule'), ('chosen_by_bic', 'BIC'),
             ('chosen_by_max_cv', 'largest CV mean'))
    width = 0.25
    for j, (key, label) in enumerate(rules):
        counts = [sum(f['push']['phase_count'][key] == k for f in seeds) for k in ks]
        ax.bar(np.array(ks) + (j - 1) * width, counts, width, label=label)
    from matplotlib.ticker import MaxNLocator
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel('seeds choosing K')
    ax.set_title(f'K chosen, {len(seeds)} seeds', fontsize=9)
    ax.legend(fontsize=7)


GAP_FLOOR = 1e-3        # nats: gaps below this are drawn on the floor line (ties with the best)


def restart_figure(seeds: list[dict], path: Path) -> Path:
    """Every EM start's training objective below its seed's best (log axis; the kept start
    and ties within 1e-3 nats on the floor line): pushing STAR / ARHMM; the mill's direct
    K = 3 and remedied (K = 4, merge) STAR starts, split grasps marked, the kept one ringed."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for k, f in enumerate(seeds):
        for model, dx in (('STAR', -0.15), ('ARHMM', 0.15)):
            obj = np.array([r['objective'] for r in f['push']['restarts'][model]])
            axes[0].plot(np.full(len(obj), k + dx), np.maximum(obj.max() - obj, GAP_FLOOR), 'o',
                         ms=4, color=COLORS[model], alpha=0.6, label=model if k == 0 else None)
        _mill_starts(axes[1], k, f['mill'])
    axes[0].set_title('pushing: every EM start (each model keeps its best)', fontsize=9)
    axes[1].set_title('pepper mill: direct K = 3 and remedied starts (STAR)', fontsize=9)
    for ax in axes:
        ax.set_xticks(range(len(seeds)))
        ax.set_xticklabels([f'{f["seed"]}' for f in seeds])
        ax.set_xlabel('seed')
        ax.set_ylabel('best objective − start\'s objective [nats]')
        ax.set_yscale('log')
        ax.axhline(GAP_FLOOR, color='k', lw=0.6, ls=':')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.0, 1.0))
        ax.text(0.0, GAP_FLOOR, f' ≤ {GAP_FLOOR:g}: the best start and its ties', fontsize=6,
                va='bottom', transform=ax.get_yaxis_transform())
    return save_figure(plt, fig, path)


def _mill_starts(ax, k: int, mill: dict) -> None:
    rows = [('direct', r) for r in mill['restarts']] + \
        [('remedy', r) for r in mill['remedy']['restarts']]
    best = max(r['objective'] for _, r in rows)
    styles = {('direct', False): ('o', 'tab:blue', 'direct, one turning phase'),
              ('direct', True): ('x', 'tab:red', 'direct, split grasp'),
              ('remedy', False): ('s', 'tab:green', 'remedied, one turning phase'),
              ('remedy', True): ('+', 'tab:orange', 'remedied, split grasp')}
    for (kind, split), (marker, color, label) in styles.items():
        sel = [r for kd, r in rows if kd == kind and bool(r['split_grasp']) == split]
        gap = [max(best - r['objective'], GAP_FLOOR) for r in sel]
        dx = -0.15 if kind == 'direct' else 0.15
        ax.plot(np.full(len(gap), k + dx), gap, marker, ms=5, color=color, alpha=0.7,
                mfc='none' if marker in 'os' else None, label=label if k == 0 else None)
    kept = [(kd, r) for kd, r in rows if r.get('kept')]
    for kd, r in kept:
        ax.plot(k + (-0.15 if kd == 'direct' else 0.15), max(best - r['objective'], GAP_FLOOR),
                'o', ms=11, mfc='none', color='k', label='kept' if k == 0 else None)
