"""The pushing experiment (paper IV-A) for one seed, with the checks the study makes of it.

Fits STAR and the ARHMM from the same starts with the shipped features (config/push.yaml)
and with the paper's features alone (config/push_paper_features.yaml); Fig. 4's prediction
errors; segmentation strict and with a ±1-step boundary tolerance, and against labels made
with other box-motion thresholds; the number of phases by the declared one-standard-error
rule next to BIC, with every phase of the chosen and the next-larger model described; the
breakaway probability as a function of the hand lag.  Returns plain JSON-able figures (the
fitted objects go into ``objects`` for the in-process callers: the live part and the tests).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from star_ros.assembler import trajectories_from_bags
from star_ros.model import save_model
from star_ros.model.selection import bic, cross_validate_n_phases, find_redundant_phases
from star_ros.taskspec import load_task_spec

from . import evaluation, plots
from .pipeline import (DemoConfig, Progress, fit_star_and_arhmm, jsonable, make_model,
                       model_metadata, model_options, name_phases_by_labels, simulate, trajs_of)

# box-motion thresholds (m per step) of the sliding label, for the sensitivity study; the
# simulator's rule is 5 mm (half the set-point advance); never tuned toward the model
LABEL_THRESHOLDS = (0.003, 0.004, 0.005, 0.006, 0.007, 0.008)
QUANTILES = (0.1, 0.5, 0.9)
MIN_OCCUPANCY = 0.02        # phases holding less of the training data are not described as sources


def paper_feature_spec():
    """The paper's transition features (hand − desired, bias): shipped next to push.yaml."""
    return load_task_spec('push_paper_features')


def prediction_figures(star, arhmm, test, spec, cfg: DemoConfig, seed: int):
    names = spec.state_names
    positions = {'box': [names.index('box_x'), names.index('box_y')],
                 'hand': [names.index('hand_x'), names.index('hand_y')]}
    rng = np.random.default_rng(seed)
    errors = {'STAR': evaluation.prediction_errors(star, test, positions, cfg.samples_per_trial, rng),
              'ARHMM': evaluation.prediction_errors(arhmm, test, positions, cfg.samples_per_trial,
                                                    rng)}
    figures = {m: {p: {'end_rms_cm': 100 * e.final_rms(p),
                       'rms_cm': (100 * e.rms(p)).tolist(),
                       'mean_cm': (100 * e.mean(p)).tolist(), 'std_cm': (100 * e.std(p)).tolist(),
                       'quantiles_cm': {str(q): (100 * np.quantile(e.errors[p], q, axis=0)).tolist()
                                        for q in QUANTILES}}
                   for p in positions} for m, e in errors.items()}
    ratio = {p: figures['STAR'][p]['end_rms_cm'] / figures['ARHMM'][p]['end_rms_cm']
             for p in positions}
    return errors, figures, ratio


def segmentation_figures(models: dict, train, test) -> dict:
    out = {}
    for m, model in models.items():
        tr, te = (evaluation.segmentation_report(model, d) for d in (train, test))
        out[m] = {'train': tr['strict'], 'test': te['strict'],
                  'train_tolerant': tr['tolerant'], 'test_tolerant': te['tolerant']}
    return out


def test_step_info(seed: int, n_episodes: int) -> list[list[dict]]:
    """Re-simulate the test episodes (deterministic in (seed, index)) for the physics of each
    step (box motion, contact fraction), which the bags do not carry."""
    from star_ros.sim.dataset import episode_rng, get_task, run_episode
    task = get_task('push')
    return [run_episode(task, episode_rng(seed, i)).step_info for i in range(n_episodes)]


def relabel(step_info: list[dict], threshold: float) -> np.ndarray:
    """The simulator's push label rule (sim/tasks.py PushTask.apply) with another threshold."""
    return np.array([2 if s['contact_fraction'] > 0 and s['box_moved'] > threshold
                     else 1 if s['contact_fraction'] >= 0.5 else 0 for s in step_info])


def label_sensitivity(models: dict, test, step_infos) -> dict:
    rows = []
    for threshold in LABEL_THRESHOLDS:
        labels = [relabel(info, threshold) for info in step_infos]
        row = {'threshold_mm': 1000 * threshold}
        for m, model in models.items():
            rep = evaluation.segmentation_report(model, test, labels)
            row[m] = {'strict': rep['strict'], 'tolerant': rep['tolerant']}
        rows.append(row)
    agree = [bool(np.array_equal(relabel(info, 0.005), ep.labels))
             for info, ep in zip(step_infos, test)]
    return {'rows': rows, 'resimulated_labels_match_bags': all(agree)}


def describe_phases(model, episodes, spec) -> list[dict]:
    """Every phase in words: its B, occupancy, what the ground truth says it covers, and the
    transitions into it with their strongest features."""
    paths = [np.asarray(model.predict((ep.states, ep.actions))) for ep in episodes]
    path, truth = np.concatenate(paths), np.concatenate([ep.labels for ep in episodes])
    words = evaluation.describe_dynamics(model, spec.state_names, spec.action_names,
                                         [f'{k}' for k in range(model.n_phases)])
    into = evaluation.strongest_transition_weights(model, model.feature_spec_.names,
                                                   list(range(model.n_phases)))
    true_names = spec.model.get('phase_names') or []
    occupancy = model.training_summary_['phase_occupancy']
    out = []
    for k in range(model.n_phases):
        mask = path == k
        counts = np.bincount(truth[mask], minlength=len(true_names)) if mask.any() else []
        out.append({
            'phase': k, 'B': words[k].split(': ', 1)[1],
            'occupancy': float(model.training_summary_['phase_occupancy'][k]),
            'viterbi_share': float(mask.mean()),
            'true_phases': {true_names[i]: int(c) for i, c in enumerate(counts) if c},
            # weights out of a phase that holds (almost) no data say nothing: left out
            'triggered_by': [{'from': r['from'], 'features': r['features']}
                             for r in into if r['to'] == k and occupancy[r['from']] >= MIN_OCCUPANCY],
        })
    return out


def phase_count_study(spec, train, test, cfg: DemoConfig, seed: int, progress: Progress) -> dict:
    """STAR for each K: CV held-out log-lik per fold, BIC, test segmentation, redundant pairs;
    K by the one-standard-error rule; the chosen and next-larger models described."""
    cv = cross_validate_n_phases(trajs_of(train), list(cfg.phase_counts), n_folds=cfg.cv_folds,
                                 transitions='star',
                                 **model_options(spec, cfg, seed, n_restarts=1))
    rule = evaluation.one_standard_error_choice(cv.fold_loglik)
    rows, models = [], {}
    for k in cfg.phase_counts:
        model = make_model(spec, k, 'star', cfg, seed)
        model.fit(trajs_of(train))
        models[k] = model
        seg = evaluation.segmentation_report(model, test)
        rows.append({'n_phases': k, 'cv_loglik': float(cv.mean_loglik[k]),
                     'cv_fold_loglik': [float(v) for v in cv.fold_loglik[k]],
                     'cv_shortfall': rule['shortfall'][k], 'cv_shortfall_se': rule['standard_errors'][k],
                     'bic': float(bic(model, trajs_of(train))),
                     'accuracy': seg['strict'], 'accuracy_tolerant': seg['tolerant'],
                     'accuracy_many_to_one': evaluation.many_to_one_accuracy(
                         [ep.labels for ep in test], seg['paths']),
                     'redundant': [jsonable(r) for r in find_redundant_phases(model, trajs_of(train))]})
    chosen = rule['chosen']
    bic_choice = min(rows, key=lambda r: r['bic'])['n_phases']
    described = {str(k): describe_phases(models[k], test, spec)
                 for k in (chosen, chosen + 1) if k in models}
    progress.info(f'K by the 1-SE rule {chosen} (largest mean CV log-lik: K={rule["best_mean"]}; '
                  f'BIC: K={bic_choice})')
    return {'rows': rows, 'chosen': chosen, 'chosen_by_max_cv': rule['best_mean'],
            'chosen_by_bic': int(bic_choice), 'described': described}


def breakaway_curve(star, spec, episodes, stiction: int = 1, sliding: int = 2) -> dict:
    """p(stiction -> sliding | s) against the hand lag (desired_x − hand_x): the model's curve
    with the other state dimensions at their median over the stiction steps, and the value at
    every Viterbi stiction step of the episodes."""
    names = spec.state_names
    ix, idx = names.index('hand_x'), names.index('desired_x')
    states, lags, probs = [], [], []
    exits = np.zeros(star.n_phases, dtype=int)      # Viterbi moves out of stiction, by target
    for ep in episodes:
        s = np.asarray(ep.states)[:-1]
        path = np.asarray(star.predict((ep.states, ep.actions)))
        prev = np.r_[-1, path[:-1]]
        leaving = (prev == stiction) & (path != stiction)
        exits += np.bincount(path[leaving], minlength=star.n_phases)
        at = np.where(prev == stiction)[0]       # transitions out of a stiction step
        if len(at):
            p = evaluation.transition_probabilities(star.params_, s[at], stiction)[:, sliding]
            states.append(s[at])
            lags += list(s[at, idx] - s[at, ix])
            probs += list(p)
    names_of = list(star.phase_names)
    exits_by_name = {names_of[k]: int(c) for k, c in enumerate(exits) if k != stiction}
    if not states:
        return {'lag_cm': [], 'probability': [], 'points_lag_cm': [], 'points_probability': [],
                'exits_from_stiction': exits_by_name}
    base = np.median(np.concatenate(states), axis=0)
    grid = np.linspace(0.0, 0.10, 101)
    sweep = np.tile(base, (len(grid), 1))
    sweep[:, ix] = sweep[:, idx] - grid
    curve = evaluation.transition_probabilities(star.params_, sweep, stiction)[:, sliding]
    return {'lag_cm': (100 * grid).tolist(), 'probability': curve.tolist(),
            'points_lag_cm': (100 * np.asarray(lags)).tolist(), 'points_probability': probs,
            'exits_from_stiction': exits_by_name}


def fit_pair(spec, train, cfg, seed, progress, label):
    star, arhmm, restarts = fit_star_and_arhmm(spec, train, 3, cfg, seed, progress,
                                               spec.model.get('phase_names'), label)
    return star, arhmm, restarts


def push_experiment(out: Path, cfg: DemoConfig, seed: int, progress: Progress) -> tuple[dict, dict]:
    """One seed of the pushing study: (figures as JSON, fitted objects)."""
    spec = load_task_spec('push')
    train_bags = simulate(out / 'bags' / 'push_train', 'push', cfg.push_train, seed, cfg, progress)
    test_bags = simulate(out / 'bags' / 'push_test', 'push', cfg.push_test, seed + 1000, cfg,
                         progress)
    train, test = trajectories_from_bags(train_bags, spec), trajectories_from_bags(test_bags, spec)
    star, arhmm, restarts = fit_pair(spec, train, cfg, seed, progress, 'push')
    (out / 'models').mkdir(parents=True, exist_ok=True)
    meta = model_metadata(spec, train_bags, train)
    save_model(out / 'models' / 'push_star.npz', star, metadata=meta)
    save_model(out / 'models' / 'push_arhmm.npz', arhmm, metadata=meta)
    errors, prediction, ratio = prediction_figures(star, arhmm, test, spec, cfg, seed)
    models = {'STAR': star, 'ARHMM': arhmm}
    segmentation = segmentation_figures(models, train, test)
    progress.info(f'box end RMS STAR {prediction["STAR"]["box"]["end_rms_cm"]:.2f} / ARHMM '
                  f'{prediction["ARHMM"]["box"]["end_rms_cm"]:.2f} cm (ratio {ratio["box"]:.2f}); '
                  f'STAR test segmentation {segmentation["STAR"]["test"]:.3f} '
                  f'(±1 step {segmentation["STAR"]["test_tolerant"]:.3f})')
    sensitivity = label_sensitivity(models, test, test_step_info(seed + 1000, cfg.push_test))
    ablation = feature_ablation(train, test, cfg, seed, progress, star)
    study = phase_count_study(spec, train, test, cfg, seed, progress)
    breakaway = breakaway_curve(star, spec, test)
    plots.prediction_error_figure(errors, ['box', 'hand'], out / 'push_prediction_errors.png')
    example = test[0]
    for m, model in models.items():
        plots.posterior_figure(model.predict_proba((example.states, example.actions)),
                               example.labels, model.phase_names,
                               out / f'push_posterior_{m.lower()}.png',
                               f'Pushing, seed {seed}: {m} smoothed phase posterior, test trial 0')
    figures = {
        'prediction': prediction, 'ratio': ratio, 'segmentation': segmentation,
        'label_sensitivity': sensitivity, 'ablation': ablation, 'phase_count': study,
        'breakaway': breakaway, 'restarts': restarts,
        'convergence': {m: [float(v) for v in model.monitor_.history] for m, model in models.items()},
        'dynamics_words': evaluation.describe_dynamics(star, spec.state_names, spec.action_names,
                                                       star.phase_names),
        'transition_weights': evaluation.strongest_transition_weights(
            star, star.feature_spec_.names, star.phase_names),
        'described': describe_phases(star, test, spec),
    }
    objects = {'spec': spec, 'star': star, 'arhmm': arhmm, 'train': train, 'test': test,
               'test_bags': test_bags, 'errors': errors}
    return jsonable(figures), objects


def feature_ablation(train_shipped, test_shipped, cfg, seed, progress, shipped_star=None) -> dict:
    """Both models with the paper's features alone, on the very same trajectories (the two
    specs differ only in ``features``, so the states and actions are identical); with
    ``shipped_star``, the share of test steps whose Viterbi phase is the same under both
    STAR models (what segmentation can tell about the transitions)."""
    spec = paper_feature_spec()
    star, arhmm, _ = fit_pair(spec, train_shipped, cfg, seed, progress, 'push, paper features')
    _, prediction, ratio = prediction_figures(star, arhmm, test_shipped, spec, cfg, seed)
    segmentation = segmentation_figures({'STAR': star, 'ARHMM': arhmm}, train_shipped, test_shipped)
    progress.info(f'paper features: box end RMS ratio {ratio["box"]:.2f}, STAR test segmentation '
                  f'{segmentation["STAR"]["test"]:.3f}')
    out = {'features': list(star.feature_spec_.names),
           'end_rms_cm': {m: {p: prediction[m][p]['end_rms_cm'] for p in ('box', 'hand')}
                          for m in prediction},
           'ratio': ratio, 'segmentation': segmentation}
    if shipped_star is not None:
        same = [np.asarray(shipped_star.predict((ep.states, ep.actions)))
                == np.asarray(star.predict((ep.states, ep.actions))) for ep in test_shipped]
        out['viterbi_agreement_with_shipped'] = float(np.mean(np.concatenate(same)))
    return out


__all__ = ['push_experiment', 'paper_feature_spec', 'relabel', 'LABEL_THRESHOLDS']
