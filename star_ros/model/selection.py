"""Metrics and model selection: segmentation accuracy, cross-validated K, BIC, redundant phases."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .criteria import bic
from .data import as_trajectories
from .numerics import design

__all__ = ['segmentation_accuracy', 'phase_order_from_labels', 'cross_validate_n_phases', 'CVResult', 'bic',
           'find_redundant_phases', 'merge_redundant_phases', 'one_standard_error_choice']


def _concat_labels(x) -> np.ndarray:
    if isinstance(x, np.ndarray):
        return x.ravel().astype(np.int64)
    x = list(x)
    if x and np.ndim(x[0]) >= 1:
        return np.concatenate([np.asarray(v).ravel() for v in x]).astype(np.int64)
    return np.asarray(x, dtype=np.int64).ravel()


def segmentation_accuracy(true, pred, n_phases: Optional[int] = None):
    """Accuracy under the best one-to-one relabelling of predicted phases (Hungarian).

    ``true``/``pred``: label arrays, or lists of per-trajectory arrays (concatenated).
    Returns ``(accuracy, permutation)`` where ``permutation[k]`` is the true label assigned
    to predicted label k (-1 if predicted label k is left unmatched because there are more
    predicted than true labels), so ``permutation[pred]`` is the relabelled prediction.
    """
    t, p = _concat_labels(true), _concat_labels(pred)
    if t.shape != p.shape:
        raise ValueError(f'segmentation_accuracy: {t.size} true labels but {p.size} predicted')
    if t.size == 0:
        raise ValueError('segmentation_accuracy: no labels')
    if t.min() < 0 or p.min() < 0:
        raise ValueError('segmentation_accuracy: labels must be non-negative')
    Kt = int(max(t.max() + 1, n_phases or 0))
    Kp = int(max(p.max() + 1, n_phases or 0))
    from scipy.optimize import linear_sum_assignment
    C = np.zeros((Kp, Kt))
    np.add.at(C, (p, t), 1)
    rows, cols = linear_sum_assignment(-C)
    perm = np.full(Kp, -1, dtype=np.int64)
    perm[rows] = cols
    acc = float(C[rows, cols].sum() / t.size)
    return acc, perm


class CVResult(dict):
    """Result of :func:`cross_validate_n_phases`; keys also readable as attributes.

    ``candidates``; ``mean_loglik`` / ``std_loglik`` (K -> held-out log-likelihood per
    transition, mean/std over folds); ``fold_loglik`` (K -> per fold); ``bic`` (K -> BIC of a
    fit on all data); ``best_n_phases`` (argmax of mean_loglik); ``best_bic_n_phases``.
    Aliases: ``mean`` = mean_loglik, ``std``, ``folds``, ``best``, ``best_bic``.
    """

    def __getattr__(self, key):
        try:
            return self[key]
        except KeyError:
            raise AttributeError(key) from None


def cross_validate_n_phases(trajectories, candidates: Sequence[int] = (1, 2, 3, 4, 5),
                            n_folds: int = 5, random_state=0, **model_kw) -> dict:
    """Held-out log-likelihood per transition for each candidate K (folds over trajectories).

    Returns a :class:`CVResult` (a dict whose keys are also attributes): ``mean_loglik``,
    ``std_loglik``, ``fold_loglik``, ``bic``, ``best_n_phases``, ``best_bic_n_phases``.
    Folds are sized so every training fold keeps ``n_folds - 1`` of ``n_folds`` trajectories.
    """
    from .model import StarModel
    trajs = as_trajectories(trajectories)
    if 'random_state' in model_kw:          # the model seed doubles as the fold seed
        random_state = model_kw.pop('random_state')
    model_kw.pop('n_phases', None)
    S = len(trajs)
    n_folds = int(min(max(2, n_folds), S))
    rng = np.random.default_rng(random_state)
    fold_of = rng.permutation(np.arange(S) % n_folds)
    folds, means, stds, bics = {}, {}, {}, {}
    for K in candidates:
        vals = []
        for f in range(n_folds):
            train = [trajs[i] for i in range(S) if fold_of[i] != f]
            test = [trajs[i] for i in range(S) if fold_of[i] == f]
            m = StarModel(n_phases=K, random_state=random_state, **model_kw).fit(train)
            n_test = sum(a.shape[0] for _, a in test)
            vals.append(m.score(test) / n_test)
        folds[K] = vals
        means[K] = float(np.mean(vals))
        stds[K] = float(np.std(vals))
        full = StarModel(n_phases=K, random_state=random_state, **model_kw).fit(trajs)
        bics[K] = bic(full, trajs)
    best, best_bic = max(means, key=means.get), min(bics, key=bics.get)
    return CVResult(candidates=list(candidates), mean_loglik=means, std_loglik=stds,
                    fold_loglik=folds, bic=bics, best_n_phases=best, best_bic_n_phases=best_bic,
                    mean=means, std=stds, folds=folds, best=best, best_bic=best_bic)


def _gauss_kl(m0, S0, m1, S1):
    """KL(N(m0, S0) || N(m1, S1)) for a batch of means (N, n) and fixed covariances."""
    n = S0.shape[0]
    S1inv = np.linalg.inv(S1)
    _, ld0 = np.linalg.slogdet(S0)
    _, ld1 = np.linalg.slogdet(S1)
    d = m1 - m0
    return 0.5 * (np.trace(S1inv @ S0) - n + ld1 - ld0 + np.einsum('ij,jk,ik->i', d, S1inv, d))


def find_redundant_phases(model, trajectories, kl_threshold: float = 2.0,
                          switch_threshold: float = 0.2, return_all: bool = False) -> list:
    """Pairs of phases that look like one phase split in two (the paper's K=4 case).

    For each pair (i, j): ``kl`` = symmetric KL divergence between the two phases'
    predictive distributions of s', averaged over the samples the pair explains;
    ``switch_rate`` = expected fraction of steps spent in {i, j} at which the phase flips
    between i and j.  A pair is ``redundant`` if kl < kl_threshold, or if it flips at
    least at ``switch_rate > switch_threshold`` while kl < 10 * kl_threshold.  Returns the
    redundant pairs (all pairs with ``return_all=True``), each a dict ``{'phases': (i, j), 'kl',
    'switch_rate', 'occupancy': (occ_i, occ_j), 'redundant'}``, most similar first.
    """
    p = model.check_fitted()
    batch, post = model.posterior(trajectories)
    K = p.n_phases
    X = design(batch.states, batch.actions)
    means = [X @ G.T for G in p.dynamics_matrix()]     # (N, n) predicted s' per phase
    out = []
    gamma, xi = post.gamma, post.xi
    for i in range(K):
        for j in range(i + 1, K):
            w = gamma[:, i] + gamma[:, j]
            if w.sum() <= 0:
                continue
            mi, mj = means[i], means[j]
            kl = 0.5 * (_gauss_kl(mi, p.Sigma[i], mj, p.Sigma[j]) + _gauss_kl(mj, p.Sigma[j], mi, p.Sigma[i]))
            kl_mean = float((w * kl).sum() / w.sum())
            flips = float(xi[:, i, j].sum() + xi[:, j, i].sum())
            inpair = float((xi[:, [i, j]][:, :, [i, j]]).sum())
            rate = flips / inpair if inpair > 0 else 0.0
            red = kl_mean < kl_threshold or (rate > switch_threshold and kl_mean < 10 * kl_threshold)
            out.append({'phases': (i, j), 'kl': kl_mean, 'switch_rate': rate,
                        'occupancy': (float(gamma[:, i].sum() / batch.n_samples),
                                      float(gamma[:, j].sum() / batch.n_samples)),
                        'redundant': bool(red)})
    out.sort(key=lambda r: r['kl'])
    return out if return_all else [r for r in out if r['redundant']]


def merge_redundant_phases(model, trajectories, max_merges: Optional[int] = None, **kw):
    """Repeatedly merge the most similar redundant pair; returns (model, list of reports)."""
    reports = []
    while model.n_phases > 1 and (max_merges is None or len(reports) < max_merges):
        pairs = [r for r in find_redundant_phases(model, trajectories, **kw) if r['redundant']]
        if not pairs:
            break
        i, j = pairs[0]['phases']
        model = model.merge_phases(i, j, trajectories)
        rep = dict(model.merge_report_)
        rep.update(kl=pairs[0]['kl'], switch_rate=pairs[0]['switch_rate'])
        reports.append(rep)
    return model, reports


def phase_order_from_labels(model, labelled) -> np.ndarray:
    """The order that renumbers a model's phases after the labels they best match.

    ``labelled``: trajectories with ``.states``, ``.actions`` and ``.labels`` (ground truth,
    e.g. from the simulator).  Returns ``order`` such that new phase j is old phase
    ``order[j]``, for ``star_ros.model.model.permute_phases(model.params_, order)``.  Phases
    that match no label (more phases than labels) take the remaining numbers.
    """
    K = model.n_phases
    true = np.concatenate([np.asarray(t.labels) for t in labelled])
    pred = np.concatenate([np.asarray(model.predict(t)) for t in labelled])
    _, perm = segmentation_accuracy(true, pred, K)   # K x K: always a full permutation
    return np.argsort(perm)          # new index j <- old phase k with perm[k] == j


def one_standard_error_choice(fold_loglik: dict) -> dict:
    """The declared K rule (one standard error, paired over the CV folds): the smallest K
    whose held-out log-likelihood per transition falls short of the best K's by no more than
    one standard error of that shortfall over the folds (the folds are the same for every K,
    so the per-fold difference removes the spread between folds that no K explains).

    ``fold_loglik``: K -> held-out log-likelihood per transition of each fold (the same folds
    for every K; :func:`cross_validate_n_phases`' ``fold_loglik``).  Returns ``chosen``,
    ``best_mean`` (K of the largest mean), ``means``, ``shortfall`` and ``standard_errors``
    (K -> the best K's mean minus this K's, and its standard error over the folds).
    """
    means = {k: float(np.mean(v)) for k, v in fold_loglik.items()}
    best = max(means, key=means.get)
    shortfall, se = {}, {}
    for k, v in fold_loglik.items():
        d = np.asarray(fold_loglik[best], dtype=float) - np.asarray(v, dtype=float)
        shortfall[k] = float(d.mean())
        se[k] = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
    chosen = min(k for k in means if shortfall[k] <= se[k])
    return {'chosen': int(chosen), 'best_mean': int(best), 'means': means,
            'shortfall': shortfall, 'standard_errors': se}
