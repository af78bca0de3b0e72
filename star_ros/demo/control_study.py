"""Beyond the paper: phase-aware MPC in closed loop with the simulator.

Held-out episodes with goals the training data never had (the exploration data has no goals:
push the box 5-15 cm to a target; turn the mill by 0.3-0.8 rad either way), each run three
times from the same simulator seed: STAR-MPC, ARHMM-MPC (same planner, same control spec,
the ARHMM fitted from the same starts as STAR) and the simulator's scripted exploration
policy.  The models are the ones the demo's study keeps for the seed (pushing: the best of
the shared starts; mill: the best over the direct and the remedied starts, ``mill_study``),
so prediction, segmentation, the mill share and control all judge one model per seed and
task.  Reported per controller: success (goal within the control spec's tolerance at the
end), final error, steps until the goal was reached for good (a failure counts as the
episode length), violations of the per-phase constraints under the simulator's true phases
per transition, and planning time; the demo pools them over its seeds (``control_stats``).
``python -m star_ros.demo.control_study --out DIR [--quick] [--seed S]``.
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

from .control_stats import episode_record
from .pipeline import DemoConfig, Progress, name_phases_by_labels, simulate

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
    """STAR and the ARHMM as the demo's study fits and keeps them for this seed."""
    from . import mill_study, push_study
    spec = load_task_spec(task)
    seed = cfg.seed + (0 if task == 'push' else 2000)
    demo_cfg = DemoConfig(restarts=cfg.restarts, seeds=(cfg.seed,), storage='sqlite3')
    bags = simulate(out / 'bags' / f'control_{task}_train', task, n_train, seed, demo_cfg, progress)
    episodes = trajectories_from_bags(bags, spec)
    if task == 'push':
        star, arhmm, _ = push_study.fit_pair(spec, episodes, demo_cfg, cfg.seed, progress, task)
        return star, arhmm
    kept = mill_study.fit_kept(spec, episodes, demo_cfg, cfg.seed, with_arhmm=True)
    return tuple(name_phases_by_labels(kept[k].model, episodes) for k in ('STAR', 'ARHMM'))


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
            'table': {n: summarize(o, steps) for n, o in outcomes.items()},
            'records': {n: [episode_record(x, steps) for x in o] for n, o in outcomes.items()}}


def summarize(outcomes, max_steps: int) -> dict:
    """One seed's figures per controller (failures count as ``max_steps`` steps)."""
    from .control_stats import controller_figures
    return controller_figures([episode_record(o, max_steps) for o in outcomes])


def median_episode(outcomes) -> int:
    """The episode shown: the one with the median final error of STAR-MPC (the lower
    median for an even count), so the plot is neither the best nor the worst case."""
    order = np.argsort([o.final_error for o in outcomes], kind='stable')
    return int(order[(len(order) - 1) // 2])


GOAL_UNITS = {'push': ('m', 1.0), 'mill': ('rad', 1.0)}


def episode_figure(task: str, study: dict, index: int, path: Path, seed: int) -> Path:
    """One closed-loop episode (chosen by :func:`median_episode`): the goal dimension of each
    controller against the goal and its tolerance band; the true phase under STAR-MPC; the
    phase probabilities STAR-MPC's plan expected for its next transition."""
    from .plots import pyplot, save_figure
    plt = pyplot()
    cs, names = study['control'], study['spec'].state_names
    dim, unit = cs.goal_dims[0], GOAL_UNITS[task][0]
    fig, (ax, axt, axp) = plt.subplots(3, 1, figsize=(9, 6.2), sharex=True,
                                       gridspec_kw={'height_ratios': [3, 0.35, 2]})
    for name in CONTROLLERS:
        o = study['outcomes'][name][index]
        ax.plot(o.states[:, dim], color=COLORS[name],
                label=f'{name}: final error {o.final_error:.3f} {unit}'
                      f'{" (success)" if o.success else ""}')
    goal = study['outcomes']['STAR-MPC'][index].goal[0]
    ax.axhline(goal, color='k', ls='--', lw=1, label='goal')
    ax.axhspan(goal - cs.tolerance[0], goal + cs.tolerance[0], color='k', alpha=0.08,
               label=f'goal ± tolerance ({cs.tolerance[0]:g} {unit})')
    ax.set_ylabel(f'{names[dim]} [{unit}]')
    ax.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    n = len(study['outcomes']['STAR-MPC'])
    ax.set_title(f'{task}, seed {seed}: closed-loop episode {index}, the median STAR-MPC final '
                 f'error of {n}', fontsize=9)
    o = study['outcomes']['STAR-MPC'][index]
    P = np.array(o.plan_phase)
    phase_names = study['spec'].phase_names or [f'phase {k}' for k in range(P.shape[1])]
    colors = [plt.cm.tab10(k) for k in range(P.shape[1])]
    from matplotlib.colors import ListedColormap
    axt.pcolormesh(np.arange(len(o.true_phases) + 1) - 0.5, [0, 1], o.true_phases[None, :],
                   cmap=ListedColormap(colors), vmin=-0.5, vmax=P.shape[1] - 0.5)
    axt.set_yticks([])
    axt.set_ylabel('true phase\n(STAR-MPC)', rotation=0, ha='right', va='center', fontsize=7)
    for k in range(P.shape[1]):
        axp.step(np.arange(len(P)), P[:, k], where='mid', color=colors[k], label=phase_names[k])
    axp.set_ylim(-0.03, 1.03)
    axp.set_xlabel('model step [0.1 s]')
    axp.set_ylabel('p(phase) planned\nfor the next step')
    axp.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0),
               title='phase (colours as\nthe true-phase strip)', title_fontsize=7)
    axp.grid(alpha=0.3)
    return save_figure(plt, fig, path)


def markdown(tables: dict, rollout: str = 'mixture') -> str:
    """One seed's table (``control.md``); failures count as the episode length in steps."""
    lines = [f'## Phase-aware control (closed loop with the simulator; {rollout} rollout)', '',
             '| task | controller | success | final error (median / mean) | steps (failure = '
             'episode length) | violations / transitions | plan ms/step (median) |',
             '|---|---|---|---|---|---|---|']
    for task, table in tables.items():
        unit = GOAL_UNITS[task][0]
        for name, r in table.items():
            ms = '-' if r['plan_ms_median'] is None else f'{r["plan_ms_median"]:.1f}'
            lines.append(f'| {task} | {name} | {r["successes"]}/{r["episodes"]} | '
                         f'{r["final_error_median"]:.3f} / {r["final_error_mean"]:.3f} {unit} | '
                         f'{r["steps_mean"]:.1f} | {r["violations"]} / {r["transitions"]} | {ms} |')
    return '\n'.join(lines) + '\n'


def evaluate_seed(out: Path, cfg: ControlStudyConfig, trained: dict,
                  progress: Progress) -> dict:
    """Both tasks of one seed with ``trained[task] = (star, arhmm)``: the studies (with the
    outcomes), ``control.md``, ``control_summary.json`` and ``control_<task>_episode.png``."""
    out = Path(out)
    results, tables = {}, {}
    for task, n_eval, steps in (('push', cfg.push_episodes, cfg.push_steps),
                                ('mill', cfg.mill_episodes, cfg.mill_steps)):
        if task not in cfg.tasks or task not in trained:
            continue
        progress.stage(f'control ({task}), seed {cfg.seed}: STAR-MPC vs ARHMM-MPC vs scripted, '
                       f'{n_eval} held-out goals')
        star, arhmm = trained[task]
        study = evaluate(task, {'STAR-MPC': star, 'ARHMM-MPC': arhmm}, n_eval, steps, cfg.seed,
                         progress, cfg.rollout)
        shown = median_episode(study['outcomes']['STAR-MPC'])
        study['figure'] = episode_figure(task, study, shown, out / f'control_{task}_episode.png',
                                         cfg.seed)
        study['shown_episode'] = shown
        results[task], tables[task] = study, study['table']
        for name, r in study['table'].items():
            progress.info(f'{task} {name}: success {r["successes"]}/{r["episodes"]}, median '
                          f'error {r["final_error_median"]:.3f}, violations {r["violations"]}/'
                          f'{r["transitions"]}')
    (out / 'control.md').write_text(markdown(tables, cfg.rollout))
    (out / 'control_summary.json').write_text(json.dumps(tables, indent=2))
    results['tables'] = tables
    return results


def run_control_study(out: Path, cfg: ControlStudyConfig | None = None,
                      progress: Progress | None = None, trained: dict | None = None) -> dict:
    """Train with the study's procedure (or take ``trained[task] = (star, arhmm)``) and
    evaluate (:func:`evaluate_seed`); the models are written to ``out/models``."""
    cfg = cfg or ControlStudyConfig()
    progress = progress or Progress()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    trained = dict(trained or {})
    for task, n_train in (('push', cfg.push_train), ('mill', cfg.mill_train)):
        if task in cfg.tasks and task not in trained:
            trained[task] = train(out, task, n_train, cfg, progress)
            (out / 'models').mkdir(exist_ok=True)
            for kind, model in zip(('star', 'arhmm'), trained[task]):
                save_model(out / 'models' / f'control_{task}_{kind}.npz', model,
                           metadata={'task_spec': load_task_spec(task).raw})
    return evaluate_seed(out, cfg, trained, progress)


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
    res = run_control_study(args.out, cfg, Progress())
    print(markdown(res['tables'], cfg.rollout), end='')
    return 0


def config_for_demo(demo_cfg: DemoConfig, seed: int) -> ControlStudyConfig:
    """The study's sizes as a stage of the demo (a quick demo runs the quick study)."""
    quick = demo_cfg.push_test < DemoConfig().push_test
    make = ControlStudyConfig.quick if quick else ControlStudyConfig
    return make(seed=seed, restarts=demo_cfg.restarts, mill_train=demo_cfg.mill_episodes,
                push_train=demo_cfg.push_train)


def run_from_demo(out: Path, demo_cfg: DemoConfig, seed: int, trained: dict,
                  progress: Progress) -> dict:
    """One seed's control study inside the demo, with the models its study kept; returns the
    JSON figures (per task: the episode records, the table and the episode shown)."""
    res = evaluate_seed(out, config_for_demo(demo_cfg, seed), trained, progress)
    return {task: {'records': res[task]['records'], 'table': res[task]['table'],
                   'shown_episode': res[task]['shown_episode']}
            for task in res if task != 'tables'}


if __name__ == '__main__':
    sys.exit(main())
