"""The main job: the paper's experiments end to end on the built-in simulator, over seeds.

simulate -> rosbag2 bags -> assemble trajectories -> train STAR and the ARHMM baseline
(same initial parameters) -> evaluate (Fig. 4 prediction errors, segmentation, the number
of phases, the pepper mill) -> the live estimator node against the simulator over DDS ->
a report directory (markdown, PNG plots, models, bags).

Everything here goes through the package's own pieces: ``star_ros.sim`` writes the bags,
``star_ros.assembler`` turns them into trajectories exactly as the trainer does, the model
files are the trainer's, and the live part runs the real ``sim`` and ``estimator`` nodes.
This module holds the configuration and the helpers shared by the experiments
(``push_study``, ``mill_study``, ``control_study``); ``study.run`` runs them over the seeds and
aggregates.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from star_ros.evaluation.k_rules import CV_RESTARTS, DEFAULT_RULE
from star_ros.model import StarModel
from star_ros.model.selection import phase_order_from_labels


@dataclass
class DemoConfig:
    """Sizes of the experiments; the defaults are the paper's numbers."""

    push_train: int = 10
    push_test: int = 10
    mill_episodes: int = 15
    mill_test: int = 10         # held-out mill episodes (not trained on)
    samples_per_trial: int = 50
    phase_counts: tuple = (2, 3, 4, 5)
    cv_folds: int = 5
    restarts: int = 10          # EM finds local optima (paper IV-B): keep the best of 10
    max_iter: int = 100
    seeds: tuple = tuple(range(10))
    # processes over seeds: one per core, at most one per seed
    workers: int = field(default_factory=lambda: max(1, min(10, os.cpu_count() or 1)))
    live: bool = True           # the live DDS part, for the first seed only
    control: bool = True        # phase-aware MPC in closed loop, every seed, the study's models
    live_timeout: float = 60.0
    storage: str = 'sqlite3'
    # the Fetch study (a robot written by others, star_ros/demo/fetch_study.py), 3 seeds
    robots: bool = True
    fetch_train: int = 16
    fetch_test: int = 8
    fetch_restarts: int = 3
    k_rule: str = DEFAULT_RULE  # the Fetch study's K rule: the trainer's default
    k_restarts: int = CV_RESTARTS   # EM starts of its CV fits: the trainer's --phases-restarts

    @property
    def seed(self) -> int:
        """The seed of the single-seed parts (live run, example plots)."""
        return int(self.seeds[0])

    @classmethod
    def quick(cls, **kw) -> 'DemoConfig':
        """A reduced run for tests: fewer trials, samples and seeds, same protocol."""
        base = dict(push_train=6, push_test=4, mill_test=5, samples_per_trial=20, cv_folds=3,
                    phase_counts=(2, 3, 4), seeds=(0, 1), restarts=4,
                    fetch_train=10, fetch_test=4, fetch_restarts=2)
        base.update(kw)
        return cls(**base)


class Progress:
    """Stage-by-stage progress on stderr, with elapsed times (and the seed, in a seed worker)."""

    def __init__(self, stream=sys.stderr, enabled: bool = True, prefix: str = '') -> None:
        self.stream, self.enabled, self.prefix, self.t0 = stream, enabled, prefix, time.monotonic()

    def stage(self, text: str) -> None:
        self._print(f'[{self._elapsed()}] {self.prefix}== {text}')

    def info(self, text: str) -> None:
        self._print(f'[{self._elapsed()}] {self.prefix}   {text}')

    def _elapsed(self) -> str:
        return f'{time.monotonic() - self.t0:6.1f}s'

    def _print(self, line: str) -> None:
        if self.enabled:
            print(line, file=self.stream, flush=True)


# ---------------------------------------------------------------------------- data

def simulate(out: Path, task: str, n_episodes: int, seed: int, cfg: DemoConfig,
             progress: Progress) -> list[Path]:
    from star_ros.sim.dataset import write_dataset
    t0 = time.monotonic()
    # inside a seed worker the seeds already use the cores: simulate in this process
    workers = 1 if cfg.workers > 1 and len(cfg.seeds) > 1 else None
    bags = write_dataset(out, task, n_episodes, seed=seed, storage=cfg.storage, workers=workers)
    progress.info(f'{task}: {len(bags)} episodes -> {out} ({time.monotonic() - t0:.1f} s)')
    return [Path(b) for b in bags]


def trajs_of(episodes):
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


def fit_star_and_arhmm(spec, train, n_phases: int, cfg: DemoConfig, seed: int,
                       progress: Progress, phase_names=None, label: str = ''):
    """STAR and the ARHMM from the very same initial parameters (paper IV-A).

    Each restart draws one start; both models run EM from it (the ARHMM's transition matrix
    is the STAR start's transitions averaged over the data), and each keeps its own best
    restart by training objective, so neither gets more tries than the other.  Returns
    (STAR, ARHMM, per-restart objectives and training segmentation of both).
    """
    trajs = trajs_of(train)
    fitted = {'star': [], 'arhmm': []}
    restarts = {'STAR': [], 'ARHMM': []}
    from .evaluation import segmentation_scores
    from .restart_choice import best_start
    for r in range(max(1, cfg.restarts)):
        star = make_model(spec, n_phases, 'star', cfg, seed * 1000 + r, phase_names, n_restarts=1)
        start = star.initial_parameters(trajs)
        star.fit(trajs, init_params=start)
        arhmm = make_model(spec, n_phases, 'arhmm', cfg, seed * 1000 + r, phase_names, n_restarts=1)
        arhmm.fit(trajs, init_params=star.arhmm_init_params(start, trajs))
        for kind, model in (('star', star), ('arhmm', arhmm)):
            summary = model.training_summary_
            restarts[kind.upper()].append({
                'objective': summary['objective'], 'n_iter': summary['n_iter'],
                'train_segmentation': segmentation_scores(model, train)['accuracy']})
            fitted[kind].append(model)
    # the best objective, near-ties (within EM's stopping tolerance) to the lowest restart
    best = {kind: models[best_start(models)] for kind, models in fitted.items()}
    for kind, models in fitted.items():
        restarts[kind.upper()][best_start(models)]['kept'] = True
    progress.info(f'{label} K={n_phases}: {cfg.restarts} EM starts each for STAR and the ARHMM; '
                  f'STAR best objective {best["star"].training_summary_["objective"]:.1f}')
    return (name_phases_by_labels(best['star'], train), name_phases_by_labels(best['arhmm'], train),
            restarts)


def name_phases_by_labels(model, labelled):
    """Renumber the phases after the ground-truth labels they match best (as the trainer does),
    so the spec's phase names apply; the model is unchanged otherwise."""
    # phase i becomes label i, so the names (given in label order, as the spec's) stay as they are
    return model.permute_phases(phase_order_from_labels(model, labelled),
                                phase_names=list(model.phase_names))


def model_metadata(spec, bags, episodes) -> dict:
    return {'task_spec': spec.raw, 'bags': [str(b) for b in bags],
            'n_episodes': len(episodes),
            'n_transitions': int(sum(len(ep.actions) for ep in episodes))}


def jsonable(obj):
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, '_asdict'):
        return jsonable(obj._asdict())
    if hasattr(obj, '__dataclass_fields__'):
        return jsonable(asdict(obj))
    return obj
