"""Synthetic STAR models and data (tests, benchmarks, examples).

:func:`make_params` builds a K-phase model whose phases differ clearly in how actions move
the state (B_k, c_k) and whose transitions depend on the state through phi(s) = [s, 1]:
phase k hands over to phase k+1 (mod K) when the state component ``s[k mod n]`` exceeds a
threshold, otherwise it stays (sticky).  Units are "metres": actions around 1 cm, noise
around 1 mm.
"""
from __future__ import annotations

import numpy as np

from .features import FeatureSpec
from .params import StarParams

__all__ = ['make_params', 'sample_dataset']


def make_params(n: int = 6, m: int = 2, K: int = 3, dynamics: str = 'full', noise: float = 1e-3,
                rng=0, kind: str = 'star', features: FeatureSpec | None = None) -> StarParams:
    rng = np.random.default_rng(rng)
    if dynamics == 'full':
        A = np.array([np.eye(n) - np.diag(rng.uniform(0.02, 0.08, n)) for _ in range(K)])
    else:
        A = np.repeat(np.eye(n)[None], K, 0)
    B = np.empty((K, n, m))
    for k in range(K):
        Bk = rng.normal(0, 0.3, (n, m))
        Bk[k % n, k % m] += 1.5 if k % 2 == 0 else -1.5    # each phase has a dominant effect
        B[k] = Bk
    c = rng.normal(0, 2e-3, (K, n)) if dynamics == 'full' else np.zeros((K, n))
    Sigma = np.empty((K, n, n))
    for k in range(K):
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        ev = (noise * rng.uniform(0.6, 1.4, n)) ** 2
        Sigma[k] = (Q * ev) @ Q.T
    if features is None:
        features = FeatureSpec.all_states(n)
    d = features.dim
    bias = int(np.flatnonzero(features.bias_mask)[0]) if features.has_bias else None
    W = np.zeros((K, K, d))
    W0 = np.zeros((K, d))
    for i in range(K):
        j = (i + 1) % K
        W[i, i, bias] = 3.0                          # stay
        if j != i:
            # hand over when the (i mod n)-th feature exceeds ~1 cm
            W[i, j, i % (d - 1)] = 300.0
            W[i, j, bias] = 0.0
    W0[0, bias] = 2.0
    if kind == 'arhmm':
        P = np.full((K, K), 0.05 / max(K - 1, 1))
        np.fill_diagonal(P, 0.95)
        return StarParams.create(kind='arhmm', A=A, B=B, c=c, Sigma=Sigma, P=P,
                                 pi=np.full(K, 1.0 / K), features=features)
    return StarParams.create(kind='star', A=A, B=B, c=c, Sigma=Sigma, W=W, W0=W0,
                             features=features)


def sample_dataset(params: StarParams, n_seq: int = 20, T: int = 100, rng=0,
                   action_scale: float = 0.01, lengths=None):
    """Trajectories ``[(states (T+1, n), actions (T, m))]`` and true phases ``[(T,)]``.

    Actions are a smooth random exploration around zero (AR(1), std ``action_scale``);
    ``lengths`` optionally gives each trajectory's number of transitions.
    """
    from .inference import sample_trajectories
    rng = np.random.default_rng(rng)
    n, m = params.n_state, params.n_action
    trajs, labels = [], []
    for i in range(n_seq):
        Ti = int(T if lengths is None else lengths[i])
        a = np.empty((Ti, m))
        x = rng.normal(0, action_scale, m)
        for t in range(Ti):
            x = 0.7 * x + np.sqrt(1 - 0.49) * rng.normal(0, action_scale, m)
            a[t] = x
        s0 = rng.normal(0, 0.01, n)
        st, ph = sample_trajectories(params, s0, a, 1, rng)
        trajs.append((st[0], a))
        labels.append(ph[0])
    return trajs, labels
