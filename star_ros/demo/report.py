"""The demo's markdown report and its machine-readable summary."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

PAPER = {'star_end_rms_cm': 3.85, 'arhmm_end_rms_cm': 11.19, 'mill_firm_fraction': 0.91}


def summary(results: dict) -> dict:
    """The figures of the report as plain JSON-able numbers."""
    push, mill = results['push'], results['mill']
    out = {
        'config': asdict(results['config']),
        'push': {
            'end_rms_cm': {m: {p: 100 * v for p, v in row.items()}
                           for m, row in push['final_rms'].items()},
            'segmentation_accuracy': push['segmentation'],
            'phase_count': {'chosen_by_cv': push['phase_count']['chosen'],
                            'rows': push['phase_count']['rows']},
        },
        'mill': {
            'turning_phase': mill['turning']['turning_phase'],
            'fraction_of_turned_samples_in_turning_phase':
                mill['turning']['fraction_in_turning_phase'],
            'turned_samples': mill['turning']['turned_samples'],
            'segmentation_accuracy': mill['segmentation']['accuracy'],
        },
    }
    if 'live' in results:
        live = results['live']
        out['live'] = {k: live[k] for k in ('online_accuracy', 'n_steps',
                                            'max_abs_diff_to_offline')}
    return out


def _fmt_cm(x: float) -> str:
    return f'{100 * x:.2f} cm'


def write_report(out: Path, results: dict) -> Path:
    push, mill = results['push'], results['mill']
    cfg = results['config']
    lines = ['# star_ros: the paper\'s experiments on the built-in simulator', '']
    lines += [
        'Reproduction of Kroemer, van Hoof, Neumann and Peters, *Learning to Predict Phases of '
        'Manipulation Tasks as Hidden States*, Section IV, with the pybullet simulation of the '
        'two-arm, five-finger robot (`star_ros.sim`). All numbers below were computed by this run; '
        'the paper\'s figures are quoted for comparison only (a simulated robot, not the real one).',
        '',
        f'Seed {cfg.seed}; {cfg.push_train} training and {cfg.push_test} test pushing trials; '
        f'{cfg.mill_episodes} pepper-mill episodes; {cfg.samples_per_trial} sampled trajectories per '
        f'test trial; EM with {cfg.restarts} restart(s), at most {cfg.max_iter} iterations.', '',
        '## Pushing (Section IV-A)', '',
        'STAR and the ARHMM baseline were learned with 3 phases, A known (identity) and only B '
        'learned, from the same initial parameters. From the initial state of each test trial, '
        f'{cfg.samples_per_trial} trajectories were sampled from each model under the recorded '
        'actions and compared with the recorded ones.', '',
        '![prediction errors](push_prediction_errors.png)', '',
        '| model | end-of-trajectory RMS error, box | hand | paper (position) |',
        '|---|---|---|---|',
    ]
    for m in ('STAR', 'ARHMM'):
        row = push['final_rms'][m]
        paper = PAPER['star_end_rms_cm' if m == 'STAR' else 'arhmm_end_rms_cm']
        lines.append(f'| {m} | {_fmt_cm(row["box"])} | {_fmt_cm(row["hand"])} | {paper} cm |')
    lines += ['', '### Segmentation against the simulator\'s ground-truth phases', '',
              'Viterbi paths, accuracy under the best one-to-one matching of learned to true phases.', '',
              '| model | training trials | test trials |', '|---|---|---|']
    for m in ('STAR', 'ARHMM'):
        seg = push['segmentation'][m]
        lines.append(f'| {m} | {seg["train"]:.3f} | {seg["test"]:.3f} |')
    lines += ['', '![STAR posterior](push_posterior_star.png)', '',
              '![ARHMM posterior](push_posterior_arhmm.png)', '',
              '### Number of phases', '',
              f'Cross-validation over training trajectories chooses **K = {push["phase_count"]["chosen"]}**.', '',
              '| K | CV held-out log-lik | BIC | test segmentation accuracy | redundant phase pairs |',
              '|---|---|---|---|---|']
    for row in push['phase_count']['rows']:
        pairs = ', '.join(f'{r.get("phases", r)}' for r in row['redundant']) or 'none'
        lines.append(f'| {row["n_phases"]} | {row["cv_loglik"]:.1f} | {row["bic"]:.1f} | '
                     f'{row["accuracy"]:.3f} | {pairs} |')
    lines += ['', '![phase count](push_phase_count.png)', '',
              '## Pepper mill (Section IV-B)', '']
    turning = mill['turning']
    names = mill['model'].phase_names
    lines += [
        f'A 3-phase STAR model on {len(mill["episodes"])} grasp-twist-release episodes. The phase '
        f'whose B couples the wrist rotation to the mill angle most is phase {turning["turning_phase"]} '
        f'(`{names[turning["turning_phase"]]}`); it is active for '
        f'**{100 * turning["fraction_in_turning_phase"]:.1f} %** of the {turning["turned_samples"]} '
        f'samples in which the mill turned (paper: {100 * PAPER["mill_firm_fraction"]:.0f} %). '
        f'Segmentation accuracy against the simulator: {mill["segmentation"]["accuracy"]:.3f}.', '',
        'Wrist-rotation → mill-angle coupling per phase: ' + ', '.join(
            f'{names[k]} {c:+.2f}' for k, c in enumerate(turning['coupling'])) + '.', '',
        '### B matrices in words', '',
    ]
    lines += [f'- {line}' for line in mill['dynamics_words']]
    lines += ['', '### Largest transition weights (standardized features, relative to staying)', '']
    for row in mill['transition_weights']:
        feats = ', '.join(f'`{f}` {w:+.2f}' for f, w in row['features'])
        lines.append(f'- {row["from"]} → {row["to"]}: {feats}')
    lines += ['', '![mill posterior](mill_posterior.png)', '']
    if 'live' in results:
        live = results['live']
        lines += ['## Live estimator over ROS 2', '',
                  f'The trained pushing model ran in the `estimator` node while the `sim` node played '
                  f'a held-out episode over Fast DDS on loopback. {live["n_steps"]} steps; online '
                  f'(filtered) accuracy **{live["online_accuracy"]:.3f}**; the node\'s posteriors '
                  f'differ from the offline filter on the recorded trajectory by at most '
                  f'{live["max_abs_diff_to_offline"]:.2e}.', '',
                  '![live](live_posterior.png)', '']
    lines += ['## Files', '', '- `models/`: the learned models (npz + JSON metadata; '
              '`ros2 run star_ros estimator --ros-args -p model_file:=models/push_star.npz`)',
              '- `bags/`: the simulated rosbag2 bags (one episode each)',
              '- `summary.json`: every figure of this report', '']
    path = out / 'report.md'
    path.write_text('\n'.join(lines))
    return path
