"""Beyond the paper: phase-aware MPC in closed loop with the simulator.

Held-out episodes with goals the training data never had (the exploration data has no goals:
push the box 5-15 cm to a target; turn the mill by 0.3-0.8 rad either way), each run three
times from the same simulator seed: STAR-MPC, ARHMM-MPC (same planner, same control spec,
the ARHMM fitted from the same start as STAR) and the simulator's scripted exploration policy.
Reported per controller: success rate (goal within the control spec's tolerance at the end),
final error, steps until the goal was reached for good, violations of the per-phase
constraints under the simulator's true phases, and planning time; plots of one closed-loop
episode per task.  ``python -m star_ros.demo.control_study --out DIR [--quick]``.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from star_ros.assembler import trajectories_from_bags
from star_ros.control import PhaseController, load_control_spec
from star_ros.control.closed_loop import run_episode
from star_ros.model import save_model
from star_ros.taskspec import load_task_spec

from .pipeline import DemoConfig, Progress, fit_star_and_arhmm, simulate

CONTROLLERS = ('STAR-MPC', 'ARHMM-MPC', 'scripted')
COLORS = {'STAR-MPC': 'tab:blue', 'ARHMM-MPC': 'tab:red', 'scripted': 'tab:gray'}


@dataclass
class ControlStudyConfig:
    push_train: int = 10
    mill_train: int = 15
    push_episodes: int = 10
    mill_episodes: int = 8
    push_steps: int = 30          # transitions per episode (the exploration push length)
    mill_steps: int = 40
    restarts: int = 10
    seed: int = 0
    tasks: tuple = ('push', 'mill')
    rollout: str = 'mixture'      # the planner's phase rollout: mixture | sampled (4 particles)

    @classmethod
    def quick(cls, **kw) -> 'ControlStudyConfig':
        base = dict(push_train=6, push_episodes=4, mill_episodes=3, restarts=3)
        base.update(kw)
        return cls(**base)


def train(out: Path, task: str, n_train: int, cfg: ControlStudyConfig, progress: Progress):
    """STAR and ARHMM from the simulator's exploration bags, as the demo pipeline trains them."""
    spec = load_task_spec(task)
    seed = cfg.seed + (0 if task == 'push' else 2000)
    demo_cfg = DemoConfig(restarts=cfg.restarts, seeds=(cfg.seed,), storage='sqlite3')
    bags = simulate(out / 'bags' / f'control_{task}_train', task, n_train, seed, demo_cfg, progress)
    episodes = trajectories_from_bags(bags, spec)
    star, arhmm, _restarts = fit_star_and_arhmm(spec, episodes, 3, demo_cfg, seed, progress,
                                                spec.model.get('phase_names'))
    return star, arhmm


def goals(task: str, n: int, seed: int) -> list[float]:
    """Goal offsets the training data never had: push 5-15 cm, mill +-(0.3-0.8) rad."""
    rng = np.random.default_rng([seed, 10])
    if task == 'push':
        return [float(d) for d in rng.uniform(0.05, 0.15, n)]
    return [float(s * d) for s, d in zip(rng.choice([-1.0, 1.0], n), rng.uniform(0.3, 0.8, n))]


def evaluate(task: str, models: dict, n_episodes: int, steps: int, seed: int,
             progress: Progress, rollout: str = 'mixture') -> dict:
    from star_ros.sim.dataset import episode_rng, get_task
    spec = load_task_spec(task)
    cs = load_control_spec(spec, phase_names=models['STAR-MPC'].phase_names)
    ep_seed = seed + (5000 if task == 'push' else 6000)
    outcomes = {c: [] for c in CONTROLLERS}
    for i, offset in enumerate(goals(task, n_episodes, seed)):
        if cs.relative:
            goal = offset
        else:          # absolute target: the box's start (episode i's reset) + the offset
            goal = get_task(task).reset(episode_rng(ep_seed, i))['box_start'][0] + offset
        for name in CONTROLLERS:
            ctl = (None if name == 'scripted'
                   else PhaseController(models[name].params_, cs, seed=seed + i, rollout=rollout))
            o = run_episode(task, spec, cs, ep_seed, i, [goal], ctl, max_steps=steps, name=name)
            outcomes[name].append(o)
        progress.info(f'{task} episode {i} (goal offset {offset:+.3f}): ' + ', '.join(
            f'{n} {outcomes[n][-1].final_error:.3f}' for n in CONTROLLERS))
    return {'spec': spec, 'control': cs, 'outcomes': outcomes,
            'table': {n: summarize(o) for n, o in outcomes.items()}}


def summarize(outcomes) -> dict:
    err = np.array([o.final_error for o in outcomes])
    reached = [o.steps_to_goal for o in outcomes if o.steps_to_goal is not None]
    ms = [t for o in outcomes for t in o.plan_ms]
    return {'episodes': len(outcomes), 'success_rate': float(np.mean([o.success for o in outcomes])),
            'final_error_median': float(np.median(err)), 'final_error_mean': float(err.mean()),
            'steps_to_goal_mean': float(np.mean(reached)) if reached else None,
            'violations': int(sum(o.total_violations for o in outcomes)),
            'transitions': int(sum(len(o.actions) for o in outcomes)),
            'plan_ms_median': float(np.median(ms)) if ms else None}


def episode_figure(task: str, study: dict, index: int, path: Path) -> Path:
    """One closed-loop episode: the goal dimension vs the goal for each controller, the
    STAR-MPC plan's phase probabilities for its next transition and the true phases."""
    from .plots import pyplot, save_figure
    plt = pyplot()
    cs, names = study['control'], study['spec'].state_names
    dim = cs.goal_dims[0]
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True,
                                  gridspec_kw={'height_ratios': [3, 2]})
    for name in CONTROLLERS:
        o = study['outcomes'][name][index]
        ax.plot(o.states[:, dim], color=COLORS[name], label=f'{name} (error {o.final_error:.3f})')
    goal = study['outcomes']['STAR-MPC'][index].goal[0]
    ax.axhline(goal, color='k', ls='--', lw=1, label='goal')
    ax.axhspan(goal - cs.tolerance[0], goal + cs.tolerance[0], color='k', alpha=0.08)
    ax.set_ylabel(names[dim])
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f'{task}: closed-loop episode {index}')
    o = study['outcomes']['STAR-MPC'][index]
    P = np.array(o.plan_phase)
    phase_names = study['spec'].phase_names or [f'phase {k}' for k in range(P.shape[1])]
    for k in range(P.shape[1]):
        axp.plot(P[:, k], label=f'p({phase_names[k]}) planned')
    axp.scatter(np.arange(len(o.true_phases)), o.true_phases / max(1, P.shape[1] - 1), s=8,
                c='k', label='true phase (0..K-1 scaled)')
    axp.set_xlabel('model step')
    axp.set_ylabel('STAR-MPC phases')
    axp.legend(fontsize=7, ncol=2)
    axp.grid(alpha=0.3)
    return save_figure(plt, fig, path)


def markdown(tables: dict, rollout: str = 'mixture') -> str:
    lines = [f'## Phase-aware control (closed loop with the simulator; {rollout} rollout)', '',
             '| task | controller | success | final error (median / mean) | steps to goal | '
             'constraint violations (transitions) | plan ms/step (median) |',
             '|---|---|---|---|---|---|---|']
    for task, table in tables.items():
        unit = 'm' if task == 'push' else 'rad'
        for name, r in table.items():
            steps = '-' if r['steps_to_goal_mean'] is None else f'{r["steps_to_goal_mean"]:.1f}'
            ms = '-' if r['plan_ms_median'] is None else f'{r["plan_ms_median"]:.1f}'
            lines.append(f'| {task} | {name} | {r["success_rate"]:.2f} ({r["episodes"]} ep.) | '
                         f'{r["final_error_median"]:.3f} / {r["final_error_mean"]:.3f} {unit} | '
                         f'{steps} | {r["violations"]} / {r["transitions"]} | {ms} |')
    return '\n'.join(lines) + '\n'


def run_control_study(out: Path, cfg: ControlStudyConfig | None = None,
                      progress: Progress | None = None, trained: dict | None = None) -> dict:
    """Train (or take ``trained[task] = (star, arhmm)``), evaluate both tasks, write
    ``control.md``, ``control_summary.json`` and ``control_<task>_episode.png`` into ``out``."""
    cfg = cfg or ControlStudyConfig()
    progress = progress or Progress()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trained = dict(trained or {})
    results, tables = {}, {}
    for task, n_train, n_eval, steps in (('push', cfg.push_train, cfg.push_episodes, cfg.push_steps),
                                         ('mill', cfg.mill_train, cfg.mill_episodes, cfg.mill_steps)):
        if task not in cfg.tasks:
            continue
        progress.stage(f'control ({task}): STAR-MPC vs ARHMM-MPC vs scripted, {n_eval} held-out goals')
        star, arhmm = trained.get(task) or train(out, task, n_train, cfg, progress)
        (out / 'models').mkdir(exist_ok=True)
        for kind, model in (('star', star), ('arhmm', arhmm)):
            save_model(out / 'models' / f'control_{task}_{kind}.npz', model,
                       metadata={'task_spec': load_task_spec(task).raw})
        study = evaluate(task, {'STAR-MPC': star, 'ARHMM-MPC': arhmm}, n_eval, steps, cfg.seed,
                         progress, cfg.rollout)
        study['figure'] = episode_figure(task, study, 0, out / f'control_{task}_episode.png')
        results[task], tables[task] = study, study['table']
        for name, r in study['table'].items():
            progress.info(f'{task} {name}: success {r["success_rate"]:.2f}, median error '
                          f'{r["final_error_median"]:.3f}, violations {r["violations"]}')
    (out / 'control.md').write_text(markdown(tables, cfg.rollout))
    (out / 'control_summary.json').write_text(json.dumps(tables, indent=2))
    results['tables'] = tables
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m star_ros.demo.control_study',
                                 description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=Path('report_control'))
    ap.add_argument('--quick', action='store_true', help='fewer training and held-out episodes')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--tasks', default='push,mill', help='comma-separated: push, mill')
    ap.add_argument('--rollout', choices=('mixture', 'sampled'), default='mixture',
                    help='phase rollout of the planner (sampled: 4 phase paths per sequence)')
    args = ap.parse_args(argv)
    cfg = (ControlStudyConfig.quick if args.quick else ControlStudyConfig)(
        seed=args.seed, tasks=tuple(args.tasks.split(',')), rollout=args.rollout)
    res = run_control_study(args.out, cfg)
    print(markdown(res['tables'], cfg.rollout), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())


def run_from_demo(out: Path, demo_cfg: DemoConfig, results: dict, progress: Progress) -> dict:
    """The study as a stage of the demo pipeline: its pushing models are reused, its sizes
    follow the demo's (a quick demo runs the quick study)."""
    quick = demo_cfg.push_test < DemoConfig().push_test
    make = ControlStudyConfig.quick if quick else ControlStudyConfig
    cfg = make(seed=demo_cfg.seed, restarts=demo_cfg.restarts, mill_train=demo_cfg.mill_episodes)
    push = results.get('push') or {}
    trained = {'push': (push['star'], push['arhmm'])} if 'star' in push else {}
    return run_control_study(out, cfg, progress, trained)
