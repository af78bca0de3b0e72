"""The main job: the paper's experiments end to end on the built-in simulator.

simulate -> rosbag2 bags -> assemble trajectories -> train STAR and the ARHMM baseline
(same initial parameters) -> evaluate (Fig. 4 prediction errors, segmentation, the number
of phases, the pepper mill) -> the live estimator node against the simulator over DDS ->
a report directory (markdown, PNG plots, models, bags).

Everything here goes through the package's own pieces: ``star_ros.sim`` writes the bags,
``star_ros.assembler`` turns them into trajectories exactly as the trainer does, the model
files are the trainer's, and the live part runs the real ``sim`` and ``estimator`` nodes.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from star_ros.assembler import trajectories_from_bags
from star_ros.model import StarModel, save_model
from star_ros.model.model import permute_phases
from star_ros.model.selection import (bic, cross_validate_n_phases, find_redundant_phases,
                                      phase_order_from_labels)
from star_ros.taskspec import load_task_spec

from . import evaluation, plots

# A step "turned the mill" when the measured cap angle changed by more than this: six times
# the noise of an angle difference (the simulated cap marker has 4 mrad noise per reading).
MILL_MIN_TURN = np.deg2rad(2.0)


@dataclass
class DemoConfig:
    """Sizes of the experiments; the defaults are the paper's numbers."""

    push_train: int = 10
    push_test: int = 10
    mill_episodes: int = 15
    samples_per_trial: int = 50
    phase_counts: tuple = (2, 3, 4)
    cv_folds: int = 5
    restarts: int = 10          # EM finds local optima (paper IV-B): keep the best of 10
    max_iter: int = 100
    seed: int = 0
    live: bool = True
    live_timeout: float = 60.0
    storage: str = 'sqlite3'

    @classmethod
    def quick(cls, **kw) -> 'DemoConfig':
        """A reduced run for tests: fewer trials and samples, same protocol."""
        base = dict(push_train=6, push_test=4, samples_per_trial=20, cv_folds=3)
        base.update(kw)
        return cls(**base)


class Progress:
    """Stage-by-stage progress on stderr, with elapsed times."""

    def __init__(self, stream=sys.stderr, enabled: bool = True) -> None:
        self.stream, self.enabled, self.t0 = stream, enabled, time.monotonic()
        self._stage_t0 = self.t0

    def stage(self, text: str) -> None:
        self._stage_t0 = time.monotonic()
        self._print(f'[{self._elapsed()}] == {text}')

    def info(self, text: str) -> None:
        self._print(f'[{self._elapsed()}]    {text}')

    def em(self, label: str):
        """An EM progress callback: an updating line on a terminal, one summary line otherwise."""
        self._em = (label, None, None)
        tty = self.enabled and self.stream.isatty()

        def callback(iteration, log_likelihood, *_):
            self._em = (label, iteration, log_likelihood)
            if tty:
                self.stream.write(f'\r[{self._elapsed()}]    {label}: EM iteration {iteration:3d} '
                                  f'log-lik {log_likelihood:12.2f}')
                self.stream.flush()
        return callback

    def end_line(self) -> None:
        """Close the line of the EM fit that just finished."""
        if not self.enabled:
            return
        label, iteration, log_likelihood = getattr(self, '_em', (None, None, None))
        if self.stream.isatty():
            self.stream.write('\n')
        elif label is not None and iteration is not None:
            self._print(f'[{self._elapsed()}]    {label}: {iteration + 1} EM iterations, '
                        f'log-lik {log_likelihood:.2f}')
        self.stream.flush()

    def _elapsed(self) -> str:
        return f'{time.monotonic() - self.t0:6.1f}s'

    def _print(self, line: str) -> None:
        if self.enabled:
            print(line, file=self.stream, flush=True)


# ---------------------------------------------------------------------------- data

def simulate(out: Path, task: str, n_episodes: int, seed: int, storage: str,
             progress: Progress) -> list[Path]:
    from star_ros.sim.dataset import write_dataset
    t0 = time.monotonic()
    bags = write_dataset(out, task, n_episodes, seed=seed, storage=storage)
    progress.info(f'{task}: {len(bags)} episodes -> {out} ({time.monotonic() - t0:.1f} s)')
    return [Path(b) for b in bags]


def _trajs(episodes):
    return [(ep.states, ep.actions) for ep in episodes]


# ---------------------------------------------------------------------------- models

def model_options(spec, cfg: DemoConfig, seed: int, n_restarts: int | None = None) -> dict:
    """StarModel options shared by every fit of the demo (the task spec's model defaults)."""
    return dict(dynamics=spec.model.get('dynamics', 'b_only'), features=spec.feature_spec(),
                n_restarts=cfg.restarts if n_restarts is None else n_restarts,
                max_iter=cfg.max_iter, random_state=seed)


def make_model(spec, n_phases: int, transitions: str, cfg: DemoConfig, seed: int,
               phase_names=None, n_restarts: int | None = None) -> StarModel:
    return StarModel(n_phases=n_phases, transitions=transitions,
                     state_names=spec.state_names, action_names=spec.action_names,
                     phase_names=phase_names, **model_options(spec, cfg, seed, n_restarts))


def fit_star_and_arhmm(spec, train, n_phases: int, cfg: DemoConfig, progress: Progress,
                       phase_names=None):
    """STAR and the ARHMM from the very same initial parameters (paper IV-A).

    Each restart draws one start; both models run EM from it (the ARHMM's transition matrix
    is the STAR start's transitions averaged over the data), and each keeps its own best
    restart by training objective, so neither gets more tries than the other.
    """
    trajs = _trajs(train)
    best = {'star': None, 'arhmm': None}
    for r in range(max(1, cfg.restarts)):
        star = make_model(spec, n_phases, 'star', cfg, cfg.seed + r, phase_names, n_restarts=1)
        start = star.initial_parameters(trajs)
        star.fit(trajs, init_params=start, callback=progress.em(f'STAR  K={n_phases} start {r}'))
        progress.end_line()
        arhmm = make_model(spec, n_phases, 'arhmm', cfg, cfg.seed + r, phase_names, n_restarts=1)
        arhmm.fit(trajs, init_params=star.arhmm_init_params(start, trajs),
                  callback=progress.em(f'ARHMM K={n_phases} start {r}'))
        progress.end_line()
        for kind, model in (('star', star), ('arhmm', arhmm)):
            objective = model.training_summary_['objective']
            if best[kind] is None or objective > best[kind].training_summary_['objective']:
                best[kind] = model
    return name_phases_by_labels(best['star'], train), name_phases_by_labels(best['arhmm'], train)


def name_phases_by_labels(model, labelled):
    """Renumber the phases after the ground-truth labels they match best (as the trainer does),
    so the spec's phase names apply; the model is unchanged otherwise."""
    model.params_ = permute_phases(model.params_, phase_order_from_labels(model, labelled))
    return model


def model_metadata(spec, bags, episodes) -> dict:
    return {'task_spec': spec.raw, 'bags': [str(b) for b in bags],
            'n_episodes': len(episodes),
            'n_transitions': int(sum(len(ep.actions) for ep in episodes))}


# ---------------------------------------------------------------------------- experiments

def push_experiment(out: Path, cfg: DemoConfig, progress: Progress) -> dict:
    spec = load_task_spec('push')
    progress.stage('pushing task (paper IV-A): simulate training and test trials')
    train_bags = simulate(out / 'bags' / 'push_train', 'push', cfg.push_train, cfg.seed,
                          cfg.storage, progress)
    test_bags = simulate(out / 'bags' / 'push_test', 'push', cfg.push_test, cfg.seed + 1000,
                         cfg.storage, progress)
    train, test = trajectories_from_bags(train_bags, spec), trajectories_from_bags(test_bags, spec)
    phase_names = spec.model.get('phase_names')

    progress.stage('pushing: learn 3-phase STAR and ARHMM from the same initial parameters')
    star, arhmm = fit_star_and_arhmm(spec, train, 3, cfg, progress, phase_names)
    (out / 'models').mkdir(parents=True, exist_ok=True)
    meta = model_metadata(spec, train_bags, train)
    save_model(out / 'models' / 'push_star.npz', star, metadata=meta)
    save_model(out / 'models' / 'push_arhmm.npz', arhmm, metadata=meta)

    progress.stage(f'pushing: sample {cfg.samples_per_trial} trajectories per test trial')
    names = spec.state_names
    positions = {'box': [names.index('box_x'), names.index('box_y')],
                 'hand': [names.index('hand_x'), names.index('hand_y')]}
    rng = np.random.default_rng(cfg.seed)
    errors = {'STAR': evaluation.prediction_errors(star, test, positions,
                                                   cfg.samples_per_trial, rng),
              'ARHMM': evaluation.prediction_errors(arhmm, test, positions,
                                                    cfg.samples_per_trial, rng)}
    plots.prediction_error_figure(errors, ['box', 'hand'], out / 'push_prediction_errors.png')
    final = {m: {p: e.final_rms(p) for p in positions} for m, e in errors.items()}
    for m, row in final.items():
        progress.info(f'{m}: end-of-trajectory RMS error box {100 * row["box"]:.2f} cm, '
                      f'hand {100 * row["hand"]:.2f} cm')

    segmentation = {}
    for m, model in (('STAR', star), ('ARHMM', arhmm)):
        segmentation[m] = {
            'train': evaluation.segmentation_scores(model, train)['accuracy'],
            'test': evaluation.segmentation_scores(model, test)['accuracy'],
        }
        progress.info(f'{m}: segmentation accuracy train {segmentation[m]["train"]:.3f}, '
                      f'test {segmentation[m]["test"]:.3f}')
    example = test[0]
    plots.posterior_figure(star.predict_proba((example.states, example.actions)), example.labels,
                           star.phase_names, out / 'push_posterior_star.png',
                           'STAR smoothed phase posterior, test trial 0')
    plots.posterior_figure(arhmm.predict_proba((example.states, example.actions)),
                           example.labels, arhmm.phase_names, out / 'push_posterior_arhmm.png',
                           'ARHMM smoothed phase posterior, test trial 0')

    progress.stage('pushing: number of phases (K = %s)' % ', '.join(map(str, cfg.phase_counts)))
    study = phase_count_study(spec, train, test, cfg, progress)
    plots.phase_count_figure(study['rows'], out / 'push_phase_count.png')

    return {
        'spec': spec, 'star': star, 'arhmm': arhmm, 'train': train, 'test': test,
        'test_bags': test_bags, 'errors': errors, 'final_rms': final,
        'segmentation': segmentation, 'phase_count': study,
    }


def phase_count_study(spec, train, test, cfg: DemoConfig, progress: Progress) -> dict:
    """Fit STAR with each K: held-out log-likelihood by cross-validation over the training
    trajectories, BIC, test segmentation, and redundant phases (paper: K=4 splits one)."""
    cv = cross_validate_n_phases(
        _trajs(train), list(cfg.phase_counts), n_folds=cfg.cv_folds, transitions='star',
        **model_options(spec, cfg, cfg.seed, n_restarts=1))
    rows = []
    for k in cfg.phase_counts:
        model = make_model(spec, k, 'star', cfg, cfg.seed)
        model.fit(_trajs(train), callback=progress.em(f'STAR K={k}'))
        progress.end_line()
        redundant = find_redundant_phases(model, _trajs(train))
        rows.append({
            'n_phases': k,
            'cv_loglik': float(cv.mean_loglik[k]),
            'bic': float(bic(model, _trajs(train))),
            'accuracy': evaluation.segmentation_scores(model, test)['accuracy'],
            'redundant': [_jsonable(r) for r in redundant],
        })
        progress.info(f'K={k}: CV log-lik {rows[-1]["cv_loglik"]:.1f}, BIC {rows[-1]["bic"]:.1f}, '
                      f'test accuracy {rows[-1]["accuracy"]:.3f}, '
                      f'redundant pairs {len(redundant)}')
    return {'rows': rows, 'chosen': int(cv.best_n_phases)}


def mill_experiment(out: Path, cfg: DemoConfig, progress: Progress) -> dict:
    spec = load_task_spec('mill')
    progress.stage('pepper mill (paper IV-B): simulate grasp-twist-release episodes')
    bags = simulate(out / 'bags' / 'mill', 'mill', cfg.mill_episodes, cfg.seed + 2000,
                    cfg.storage, progress)
    episodes = trajectories_from_bags(bags, spec)
    progress.stage('pepper mill: learn a 3-phase STAR model')
    phase_names = spec.model.get('phase_names')
    model = make_model(spec, 3, 'star', cfg, cfg.seed, phase_names)
    model.fit(_trajs(episodes), callback=progress.em('STAR mill'))
    progress.end_line()
    name_phases_by_labels(model, episodes)
    (out / 'models').mkdir(parents=True, exist_ok=True)
    save_model(out / 'models' / 'mill_star.npz', model,
               metadata=model_metadata(spec, bags, episodes))
    names = spec.state_names
    turning = evaluation.turning_phase_analysis(
        model, episodes, angle_index=names.index('mill_angle'),
        rotation_index=spec.action_names.index('wrist_rotation'), min_turn=MILL_MIN_TURN)
    progress.info(f'phase {turning["turning_phase"]} turns the mill; it holds '
                  f'{100 * turning["fraction_in_turning_phase"]:.1f} % of the '
                  f'{turning["turned_samples"]} samples in which the mill turned')
    segmentation = evaluation.segmentation_scores(model, episodes)
    progress.info(f'segmentation accuracy against the simulator: {segmentation["accuracy"]:.3f}')
    feature_names = model.features.names
    example = episodes[0]
    plots.posterior_figure(model.predict_proba((example.states, example.actions)), example.labels,
                           model.phase_names, out / 'mill_posterior.png',
                           'Pepper mill: STAR smoothed phase posterior, episode 0',
                           states=np.asarray(example.states)[:-1], state_names=names)
    return {
        'spec': spec, 'model': model, 'episodes': episodes, 'turning': turning,
        'segmentation': segmentation,
        'dynamics_words': evaluation.describe_dynamics(model, names, spec.action_names,
                                                       model.phase_names),
        'transition_weights': evaluation.strongest_transition_weights(
            model, feature_names, model.phase_names),
    }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, '_asdict'):
        return _jsonable(obj._asdict())
    if hasattr(obj, '__dataclass_fields__'):
        return _jsonable(asdict(obj))
    return obj


def run(out: Path, cfg: DemoConfig, progress: Progress | None = None) -> dict:
    """Run every experiment, write the report directory, return the results."""
    from . import report
    progress = progress or Progress()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = {'config': cfg}
    results['push'] = push_experiment(out, cfg, progress)
    results['mill'] = mill_experiment(out, cfg, progress)
    from .control_study import run_from_demo     # issue 10: phase-aware MPC in closed loop
    results['control'] = run_from_demo(out, cfg, results, progress)
    if cfg.live:
        from . import live
        progress.stage('live: the estimator node against the simulator over ROS 2 (DDS)')
        results['live'] = live.run_live(out, results['push'], cfg, progress)
    progress.stage('report')
    path = report.write_report(out, results)
    (out / 'summary.json').write_text(json.dumps(report.summary(results), indent=2))
    progress.info(f'report written to {path}')
    return results
