"""Evaluation of learned phase models, as in the paper's experiments (Section IV).

Pure functions over trajectories and fitted models (no ROS, no plotting), so the demo,
the report and the tests share them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from star_ros.model import featuremap
from star_ros.model.describe import action_effects, transition_drivers
from star_ros.model.scores import tolerant_accuracy
from star_ros.model.selection import one_standard_error_choice, segmentation_accuracy

__all__ = [
    'PredictionErrors', 'prediction_errors', 'segmentation_scores', 'turning_phase_analysis',
    'describe_dynamics', 'strongest_transition_weights',
    'one_standard_error_choice', 'tolerant_accuracy',     # star_ros.model's, used here
]


@dataclass
class PredictionErrors:
    """Errors of open-loop predictions sampled from a model (paper Fig. 4 protocol).

    ``errors[name]`` has shape ``(n_trials * n_samples, T + 1)``: the Euclidean distance
    between the sampled and the recorded position ``name`` at each prediction horizon
    (horizon 0 is the given initial state, so its error is 0).
    """

    errors: dict[str, np.ndarray]
    n_trials: int
    n_samples: int

    def mean(self, name: str) -> np.ndarray:
        return self.errors[name].mean(axis=0)

    def std(self, name: str) -> np.ndarray:
        return self.errors[name].std(axis=0)

    def rms(self, name: str) -> np.ndarray:
        return np.sqrt(np.mean(self.errors[name] ** 2, axis=0))

    def final_rms(self, name: str) -> float:
        return float(self.rms(name)[-1])


def prediction_errors(model, episodes, positions: dict[str, list[int]], n_samples: int,
                      rng: np.random.Generator) -> PredictionErrors:
    """Sample ``n_samples`` trajectories per test episode from its initial state under its
    recorded actions and measure the position errors against the recording.

    ``positions`` maps a name (``box``, ``hand``) to the state indices of that position.
    Episodes must all have the same length (the paper's fixed 30-step trials); shorter
    horizons of unequal episodes are truncated to the shortest.
    """
    horizon = min(len(ep.actions) for ep in episodes)
    errors = {name: [] for name in positions}
    for ep in episodes:
        actions = np.asarray(ep.actions)[:horizon]
        recorded = np.asarray(ep.states)[:horizon + 1]
        sampled, _ = model.sample(recorded[0], actions, n_samples, rng)
        for name, idx in positions.items():
            diff = sampled[:, :, idx] - recorded[None, :, idx]
            errors[name].append(np.linalg.norm(diff, axis=-1))
    return PredictionErrors({k: np.concatenate(v) for k, v in errors.items()},
                            n_trials=len(episodes), n_samples=n_samples)


def _phase_paths(model, episodes) -> list[np.ndarray]:
    """The Viterbi phase path of every episode."""
    return [np.asarray(model.predict((ep.states, ep.actions))) for ep in episodes]


def segmentation_scores(model, episodes) -> dict:
    """Viterbi segmentation of labelled episodes against the ground truth.

    Returns the accuracy under the best one-to-one matching of model phases to true phases
    (pooled over all episodes, so one permutation serves the whole data set), the
    permutation, and the per-step decoded paths.
    """
    true = np.concatenate([np.asarray(ep.labels) for ep in episodes])
    paths = _phase_paths(model, episodes)
    pred = np.concatenate(paths)
    n_phases = max(model.n_phases, int(true.max()) + 1)
    accuracy, permutation = segmentation_accuracy(true, pred, n_phases)
    return {'accuracy': float(accuracy), 'permutation': permutation, 'paths': paths}


def turning_phase_analysis(model, episodes, angle_index: int, rotation_index: int,
                           min_turn: float) -> dict:
    """Which learned phase turns the mill (paper: the firm-grasp phase, active for 91 % of
    the samples in which the mill turned).

    The turning phase is the one whose B couples the wrist rotation to the mill angle most
    strongly (found from the parameters, not from the labels).  A sample "turned the mill"
    when the mill angle changed by more than ``min_turn`` radians during the step.
    """
    B = model.params_.B
    coupling = B[:, angle_index, rotation_index]
    turning_phase = int(np.argmax(coupling))
    paths = _phase_paths(model, episodes)
    turned, in_phase = 0, 0
    for ep, path in zip(episodes, paths):
        states = np.asarray(ep.states)
        moved = np.abs(np.diff(states[:, angle_index])) > min_turn
        turned += int(moved.sum())
        in_phase += int(np.sum(moved & (path == turning_phase)))
    return {
        'turning_phase': turning_phase,
        'coupling': coupling,
        'turned_samples': turned,
        'fraction_in_turning_phase': in_phase / turned if turned else float('nan'),
        'paths': paths,
    }


def describe_dynamics(model, state_names, action_names, phase_names,
                      threshold: float = 0.1) -> list[str]:
    """Per-phase B matrices in words: which action moves which state dimension."""
    lines = []
    for k, effects in enumerate(action_effects(model.params_, state_names, action_names,
                                               threshold)):
        words = '; '.join(f'{action} -> {state} ({value:+.3g})' for action, state, value in effects)
        lines.append(f'phase {k} ({phase_names[k]}): {words or "no action has an effect"}')
    return lines


def strongest_transition_weights(model, feature_names, phase_names, top: int = 2) -> list[dict]:
    """For each transition i -> j, the features with the largest weights relative to staying
    (standardized features), in phase order."""
    rows = transition_drivers(model.params_, feature_names, top=top)
    rows.sort(key=lambda r: (r['from'], r['to']))
    return [{'from': phase_names[r['from']], 'to': phase_names[r['to']],
             'features': r['features']} for r in rows]


# ---------------------------------------------------------------------------- study metrics

def segmentation_report(model, episodes, labels=None) -> dict:
    """Strict and ±1-step tolerant Viterbi segmentation accuracy (``labels`` override the
    episodes' own, e.g. relabelled with another threshold)."""
    true = [np.asarray(ep.labels) for ep in episodes] if labels is None else labels
    paths = _phase_paths(model, episodes)
    n_phases = max(model.n_phases, int(max(t.max() for t in true)) + 1)
    strict, permutation = segmentation_accuracy(np.concatenate(true), np.concatenate(paths),
                                                n_phases)
    return {'strict': float(strict),
            'tolerant': float(tolerant_accuracy(true, paths, permutation, 1)),
            'permutation': permutation, 'paths': paths}


def predicted_phase_paths(model, episodes) -> list[np.ndarray]:
    """The phase predicted one step ahead for every transition t: argmax of
    p(rho_t | s_0..s_t, a_0..a_{t-1}), i.e. before s_{t+1} (the step's outcome) is seen, as
    the live estimator's prior."""
    paths = []
    for ep in episodes:
        state = model.filter_init()
        path = []
        states, actions = np.asarray(ep.states), np.asarray(ep.actions)
        for t in range(len(actions)):
            result = model.filter_step(state, states[t], actions[t])
            path.append(int(np.argmax(result.phase_prior)))
            state = result.state
        paths.append(np.asarray(path))
    return paths


def transition_probabilities(params, states: np.ndarray, source: int) -> np.ndarray:
    """p(rho_t = j | rho_{t-1} = source, s_t) for each row of ``states`` (STAR params)."""
    phi = featuremap.evaluate(np.asarray(states, dtype=float), params.feature_matrix,
                              params.feature_offset, params.feature_ops)
    phi = (phi - params.feature_mean) / params.feature_scale
    logits = phi @ np.asarray(params.W)[source].T
    logits -= logits.max(axis=1, keepdims=True)
    prob = np.exp(logits)
    return prob / prob.sum(axis=1, keepdims=True)


def many_to_one_accuracy(true_paths, pred_paths) -> float:
    """Share of steps right when every model phase is read as the true phase it overlaps most
    (several model phases may map to one true phase): a K > 3 model that splits a true phase
    in two is not penalized for it, as one-to-one matching penalizes it by construction."""
    true, pred = np.concatenate(true_paths), np.concatenate(pred_paths)
    hits = 0
    for k in np.unique(pred):
        hits += int(np.bincount(true[pred == k]).max())
    return hits / len(true) if len(true) else float('nan')


# a breakaway curve rising by less than this over 0-10 cm of hand lag does not make the
# breakaway depend on the spring force (the seed's model routes it through another phase)
FLAT_BREAKAWAY_RISE = 0.2


def is_flat_breakaway(curve: dict) -> bool:
    """Whether a ``breakaway_curve`` hardly rises with the hand lag."""
    p = np.asarray(curve.get('probability', []), dtype=float)
    return bool(p.size == 0 or p.max() - p.min() < FLAT_BREAKAWAY_RISE)
