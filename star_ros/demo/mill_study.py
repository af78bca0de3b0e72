"""The pepper-mill experiment (paper IV-B) for one seed, scored on held-out episodes.

A 3-phase STAR model is learned from the training episodes (the best of ``cfg.restarts`` EM
starts by training objective; every start is kept for the restart spread).  On held-out
episodes (other seeds, never trained on): the share of the samples in which the mill turned
that lie in the firm-grasp phase, by Viterbi (which sees the cap turn) and by the phase
predicted one step ahead (before the turn is seen); the segmentation and where it errs.
The split-grasp optimum (two phases that both couple the wrist to the mill) is measured over
the starts, and so is the remedy: start EM with one phase more and merge the two most
similar phases (``StarModel.merge_phases``), then continue EM.  The split grasp often has
the better training objective among the direct starts, so best-of-N alone does not avoid
it; the model kept is the best training objective over the direct and the remedied starts.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from star_ros.assembler import trajectories_from_bags
from star_ros.model import save_model
from star_ros.model.selection import find_redundant_phases
from star_ros.taskspec import load_task_spec

from . import evaluation, plots
from .restart_choice import best_start, tie_tolerance
from .pipeline import (DemoConfig, Progress, jsonable, make_model, model_metadata,
                       name_phases_by_labels, simulate, trajs_of)

# A step "turned the mill" when the measured cap angle changed by more than this: six times
# the noise of an angle difference (the simulated cap marker has 4 mrad noise per reading).
MILL_MIN_TURN = np.deg2rad(2.0)
# A fit couples the wrist to the mill in two phases ("split grasp") when its second-largest
# wrist -> mill-angle coupling is at least this share of the largest.
SPLIT_SHARE = 0.3


def wrist_coupling(model, spec) -> np.ndarray:
    B = model.params_.B
    return B[:, spec.state_names.index('mill_angle'), spec.action_names.index('wrist_rotation')]


def is_split(coupling) -> bool:
    c = np.sort(np.asarray(coupling))[::-1]
    return bool(c[0] > 0 and c[1] >= SPLIT_SHARE * c[0])


def firm_shares(model, spec, episodes) -> dict:
    """Share of turned samples in the turning phase by Viterbi and by the predicted phase;
    each missed predicted sample classified by whether the wrist was commanded in that step."""
    coupling = wrist_coupling(model, spec)
    turning = int(np.argmax(coupling))
    angle = spec.state_names.index('mill_angle')
    wrist = spec.action_names.index('wrist_rotation')
    viterbi = [np.asarray(p) for p in model.predict([(e.states, e.actions) for e in episodes])]
    predicted = evaluation.predicted_phase_paths(model, episodes)
    turned = hit_v = hit_p = carry_over = first_twist = 0
    yaw = spec.state_names.index('desired_wrist_yaw')
    missed_yaw, hit_yaw = [], []
    for ep, pv, pp in zip(episodes, viterbi, predicted):
        states, actions = np.asarray(ep.states), np.asarray(ep.actions)
        moved = np.abs(np.diff(states[:, angle])) > MILL_MIN_TURN
        turned += int(moved.sum())
        hit_v += int(np.sum(moved & (pv == turning)))
        hit_p += int(np.sum(moved & (pp == turning)))
        missed = moved & (pp != turning)
        twisting = np.abs(actions[:, wrist]) > 1e-9
        carry_over += int(np.sum(missed & ~twisting))
        first_twist += int(np.sum(missed & twisting & ~np.r_[False, twisting[:-1]]))
        missed_yaw += states[:-1][missed, yaw].tolist()
        hit_yaw += states[:-1][moved & (pp == turning), yaw].tolist()
    share = (lambda h: h / turned if turned else float('nan'))
    return {'turning_phase': turning, 'coupling': coupling.tolist(), 'turned_samples': turned,
            'viterbi_share': share(hit_v), 'predicted_share': share(hit_p),
            'predicted_missed': turned - hit_p, 'predicted_missed_wrist_idle': carry_over,
            'predicted_missed_first_twist': first_twist,
            # the paper's mill features include the (absolute) desired wrist yaw: where misses lie
            'missed_desired_wrist_yaw': missed_yaw,
            'hit_desired_wrist_yaw_range': [min(hit_yaw), max(hit_yaw)] if hit_yaw else [],
            'split_grasp': is_split(coupling)}


def segmentation_errors(model, spec, episodes) -> dict:
    """Viterbi segmentation (strict, ±1 step) and the errors by the kind of step: what the
    commanded action was (closing, opening, twisting, holding) and the true -> model phase."""
    rep = evaluation.segmentation_report(model, episodes)
    names = spec.model.get('phase_names')
    isig, iwr = spec.action_names.index('synergy_delta'), spec.action_names.index('wrist_rotation')
    by_action, by_pair = {}, {}
    for ep, path in zip(episodes, rep['paths']):
        mapped = rep['permutation'][path]
        actions = np.asarray(ep.actions)
        for t in np.where(mapped != ep.labels)[0]:
            a = actions[t]
            kind = ('twisting' if abs(a[iwr]) > 1e-9 else 'closing' if a[isig] > 1e-9
                    else 'opening' if a[isig] < -1e-9 else 'holding')
            by_action[kind] = by_action.get(kind, 0) + 1
            pair = f'{names[ep.labels[t]]} -> {names[mapped[t]]}'
            by_pair[pair] = by_pair.get(pair, 0) + 1
    n = int(sum(len(ep.labels) for ep in episodes))
    return {'strict': rep['strict'], 'tolerant': rep['tolerant'], 'n_steps': n,
            'errors_by_action': by_action, 'errors_by_true_and_model_phase': by_pair}


# friction-capacity margins of the firm label for the sensitivity study (the simulator's rule:
# 3x the cap friction, sim/mill.py FIRM_MARGIN); never tuned toward the model
FIRM_MARGINS = (1.0, 1.5, 2.0, 3.0, 4.0)


def relabel_mill(step_info: list[dict], margin: float) -> np.ndarray:
    """The simulator's mill label rule (sim/mill.py MillTask.apply) with another margin."""
    from star_ros.sim.mill import MillTask
    labels = []
    for s in step_info:
        phase = 2 if s['capacity'] >= margin * s['cap_friction'] else 1 if s['touch'] > 0 else 0
        if s['touch'] > 0 and abs(s['hand_turned']) >= MillTask.TWIST_MIN:
            ratio = s['cap_turned'] / s['hand_turned']
            if ratio >= 0.5:
                phase = 2
            elif ratio < 0.2 and phase == 2:
                phase = 1
        labels.append(phase)
    return np.asarray(labels)


def margin_sensitivity(model, held_out, seed: int, n_episodes: int) -> dict:
    """Held-out mill segmentation against labels made with other firm-grasp margins, from the
    re-simulated physics of the held-out episodes (deterministic in (seed, index))."""
    from star_ros.sim.dataset import episode_rng, get_task, run_episode
    task = get_task('mill')
    infos = [run_episode(task, episode_rng(seed, i)).step_info for i in range(n_episodes)]
    rows = []
    for margin in FIRM_MARGINS:
        rep = evaluation.segmentation_report(model, held_out, [relabel_mill(i, margin) for i in infos])
        rows.append({'margin': margin, 'strict': rep['strict'], 'tolerant': rep['tolerant']})
    match = all(np.array_equal(relabel_mill(i, 3.0), ep.labels) for i, ep in zip(infos, held_out))
    return {'rows': rows, 'resimulated_labels_match_bags': bool(match)}


def fit_restarts(spec, train, cfg: DemoConfig, seed: int, n_phases: int = 3,
                 with_arhmm: bool = False) -> tuple[list, list]:
    """STAR from each of ``cfg.restarts`` starts and, with ``with_arhmm``, the ARHMM from the
    same start (its transition matrix the start's transitions averaged over the data)."""
    stars, arhmms = [], []
    names = spec.model.get('phase_names') if n_phases == 3 else None
    for r in range(max(1, cfg.restarts)):
        star = make_model(spec, n_phases, 'star', cfg, seed * 1000 + r, names, n_restarts=1)
        start = star.initial_parameters(trajs_of(train))
        stars.append(star.fit(trajs_of(train), init_params=start))
        if with_arhmm:
            arhmm = make_model(spec, n_phases, 'arhmm', cfg, seed * 1000 + r, names, n_restarts=1)
            arhmms.append(arhmm.fit(trajs_of(train),
                                    init_params=star.arhmm_init_params(start, trajs_of(train))))
    return stars, arhmms


def merged_from_larger(larger, train, spec):
    """The remedy: merge the two most similar phases of a K+1 fit (continuing EM)."""
    pairs = find_redundant_phases(larger, trajs_of(train), return_all=True)
    i, j = pairs[0]['phases']
    merged = larger.merge_phases(i, j, trajs_of(train))
    merged.phase_names = spec.model.get('phase_names')
    return merged


@dataclass
class KeptFit:
    """The starts of one model kind and the one kept (the best training objective over the
    direct and the remedied starts, near-ties to the first: ``restart_choice``)."""

    direct: list
    remedied: list
    model: object
    direct_best: object
    remedy_best: object
    selected: str          # 'direct' | 'remedy'
    kept_index: int        # in direct + remedied


def _keep(direct: list, remedied: list) -> KeptFit:
    candidates = direct + remedied
    i = best_start(candidates)
    return KeptFit(direct, remedied, candidates[i], direct[best_start(direct)],
                   remedied[best_start(remedied)], 'direct' if i < len(direct) else 'remedy', i)


def fit_kept(spec, train, cfg: DemoConfig, seed: int, with_arhmm: bool = False) -> dict:
    """The direct K=3 starts and the remedied ones (K=4, merge) of STAR and, with
    ``with_arhmm``, of the ARHMM from the same starts; ``{'STAR': KeptFit, 'ARHMM': ...}``.
    No labels enter the choice."""
    direct, direct_arhmm = fit_restarts(spec, train, cfg, seed, 3, with_arhmm)
    larger, larger_arhmm = fit_restarts(spec, train, cfg, seed, 4, with_arhmm)
    kept = {'STAR': _keep(direct, [merged_from_larger(m, train, spec) for m in larger])}
    if with_arhmm:
        kept['ARHMM'] = _keep(direct_arhmm,
                              [merged_from_larger(m, train, spec) for m in larger_arhmm])
    return kept


def feature_ablation(train_bags, held_out_bags, cfg, seed) -> dict:
    """The same procedure with the desired wrist yaw left out of the transition features
    (config/mill_no_wrist_yaw_feature.yaml; the same trajectories, only phi(s) differs)."""
    spec = load_task_spec('mill_no_wrist_yaw_feature')
    train = trajectories_from_bags(train_bags, spec)
    held_out = trajectories_from_bags(held_out_bags, spec)
    kept = fit_kept(spec, train, cfg, seed)['STAR']
    seg = evaluation.segmentation_report(kept.model, held_out)
    return {'features': list(kept.model.feature_spec_.names),
            'held_out': firm_shares(kept.model, spec, held_out),
            'segmentation': {'strict': seg['strict'], 'tolerant': seg['tolerant']},
            'split_starts': sum(is_split(wrist_coupling(m, spec)) for m in kept.direct),
            'selected': kept.selected}


def restart_rows(models, spec, held_out, kept=None) -> list[dict]:
    rows = []
    for model in models:
        shares = firm_shares(model, spec, held_out)
        rows.append({'objective': model.training_summary_['objective'], 'kept': model is kept,
                     'viterbi_share': shares['viterbi_share'],
                     'predicted_share': shares['predicted_share'],
                     'split_grasp': shares['split_grasp']})
    return rows


def mill_experiment(out: Path, cfg: DemoConfig, seed: int, progress: Progress) -> tuple[dict, dict]:
    spec = load_task_spec('mill')
    bags = simulate(out / 'bags' / 'mill', 'mill', cfg.mill_episodes, seed + 2000, cfg, progress)
    test_bags = simulate(out / 'bags' / 'mill_test', 'mill', cfg.mill_test, seed + 3000, cfg,
                         progress)
    train, held_out = trajectories_from_bags(bags, spec), trajectories_from_bags(test_bags, spec)
    kept = fit_kept(spec, train, cfg, seed, with_arhmm=True)
    k = kept['STAR']
    model, starts, remedied = k.model, k.direct, k.remedied
    name_phases_by_labels(model, train)
    arhmm = name_phases_by_labels(kept['ARHMM'].model, train)
    (out / 'models').mkdir(parents=True, exist_ok=True)
    meta = model_metadata(spec, bags, train)
    save_model(out / 'models' / 'mill_star.npz', model, metadata=meta)
    save_model(out / 'models' / 'mill_arhmm.npz', arhmm, metadata=meta)
    shares = {'held_out': firm_shares(model, spec, held_out),
              'train': firm_shares(model, spec, train)}
    figures = {
        'shares': shares,
        'segmentation': {'held_out': segmentation_errors(model, spec, held_out),
                         'train': segmentation_errors(model, spec, train)},
        'restarts': restart_rows(starts, spec, held_out, model),
        'remedy': {'method': 'K=4 start, merge the two most similar phases, continue EM',
                   'restarts': restart_rows(remedied, spec, held_out, model),
                   'best': firm_shares(k.remedy_best, spec, held_out)},
        'direct_best': firm_shares(k.direct_best, spec, held_out),
        'tie_tolerance': tie_tolerance(model),
        'arhmm': {'selected': kept['ARHMM'].selected,
                  'objective': arhmm.training_summary_['objective'],
                  'split_grasp': is_split(wrist_coupling(arhmm, spec)),
                  'segmentation': segmentation_errors(arhmm, spec, held_out)},
        'margin_sensitivity': margin_sensitivity(model, held_out, seed + 3000, cfg.mill_test),
        'ablation': feature_ablation(bags, test_bags, cfg, seed),
        'selected': k.selected,
        'convergence': [float(v) for v in model.monitor_.history],
        'dynamics_words': evaluation.describe_dynamics(model, spec.state_names, spec.action_names,
                                                       model.phase_names),
        'transition_weights': evaluation.strongest_transition_weights(
            model, model.feature_spec_.names, model.phase_names),
        'n_train': len(train), 'n_held_out': len(held_out),
    }
    h = shares['held_out']
    progress.info(f'mill held-out: firm share Viterbi {h["viterbi_share"]:.3f}, predicted '
                  f'{h["predicted_share"]:.3f} ({h["turned_samples"]} turned samples; without the '
                  f'wrist-yaw feature {figures["ablation"]["held_out"]["predicted_share"]:.3f}); '
                  f'split-grasp starts {sum(r["split_grasp"] for r in figures["restarts"])}/'
                  f'{len(starts)}, after the remedy '
                  f'{sum(r["split_grasp"] for r in figures["remedy"]["restarts"])}/{len(remedied)}')
    example = held_out[0]
    plots.posterior_figure(model.predict_proba((example.states, example.actions)), example.labels,
                           model.phase_names, out / 'mill_posterior.png',
                           f'Pepper mill, seed {seed}: STAR smoothed phase posterior, held-out episode 0',
                           states=np.asarray(example.states)[:-1], state_names=spec.state_names)
    return jsonable(figures), {'spec': spec, 'model': model, 'star': model, 'arhmm': arhmm,
                               'train': train, 'held_out': held_out}
