"""The feature-major softmax kernels (model/softmaxkernels.py) against the row-major terms
they replace on the blocked path: the scalar exp and log against numpy's, and the blocked
value, gradient and Hessian against ``SoftmaxRegressionTerms`` on the same rows, with and
without the pruning of negligible rows, bit-identical for any thread count."""
from types import SimpleNamespace

import numpy as np
import pytest

from star_ros.model import parallel, softmaxkernels
from star_ros.model.components.softmax_regression import (BlockedSoftmaxTerms,
                                                         SoftmaxRegressionTerms)


def _ulps(x, ref):
    return np.max(np.abs(x - ref) / np.spacing(np.abs(ref)))


def test_exp_is_within_one_ulp_of_numpy_and_zero_below_the_floor():
    x = np.r_[np.linspace(-708.0, 0.0, 200_001), -1e-300, -0.0, 0.0]
    out = np.empty_like(x)
    softmaxkernels.exp_into(x, out)
    assert _ulps(out, np.exp(x)) <= 1.0
    assert out[-1] == 1.0
    tail = np.array([-708.5, -745.2, -1e5, -np.inf, np.nan])
    out = np.empty_like(tail)
    softmaxkernels.exp_into(tail, out)
    assert np.array_equal(out[:4], np.zeros(4)) and np.isnan(out[4])


@pytest.mark.parametrize('lo, hi', [(1.0, 64.0), (1e-300, 1e300)])
def test_log_is_within_three_ulp_of_numpy(lo, hi):
    x = np.exp(np.random.default_rng(0).uniform(np.log(lo), np.log(hi), 200_000))
    x = np.r_[x, 1.0, 2.0, np.sqrt(2.0), np.sqrt(0.5), 3.0]
    out = np.empty_like(x)
    softmaxkernels.log_into(x, out)
    ref = np.log(x)
    nonzero = ref != 0
    assert _ulps(out[nonzero], ref[nonzero]) <= 3.0
    assert np.all(out[~nonzero] == 0.0)


def _plan(N, n_threads):
    batch = SimpleNamespace(n_samples=N, n_seq=1, lengths=np.array([N]), order=np.array([0]))
    return parallel.EMPlan(batch, n_threads)


def _problem(N=20_000, d=7, K=4, negligible=0.0, seed=0):
    """Features with a bias column, soft targets (some rows of weight 0 or 1e-14), W."""
    rng = np.random.default_rng(seed)
    Phi = np.c_[rng.normal(size=(N, d - 1)) * 2.0, np.ones(N)]
    L = rng.dirichlet(np.ones(K), N) * rng.uniform(0.1, 1.0, (N, 1))
    gone = rng.random(N) < negligible
    L[gone] *= rng.choice([0.0, 1e-14], size=(int(gone.sum()), 1))
    W = rng.normal(size=(K, d)) * 3.0           # logits spread over tens of nats
    return Phi, L, W.ravel()


@pytest.mark.parametrize('negligible', [0.0, 0.6])
def test_blocked_terms_equal_the_row_major_terms(negligible):
    Phi, L, w = _problem(negligible=negligible)
    plan = _plan(Phi.shape[0], 2)
    blocked = BlockedSoftmaxTerms(plan, Phi, L)
    assert len(blocked.bounds) - 1 == len(plan.blocks(Phi.shape[0])) > 2
    assert np.diff(blocked.bounds).max() > softmaxkernels.CHUNK   # blocks of several chunks
    assert (blocked.n_rows < Phi.shape[0]) == (negligible > 0)   # pruned, or all kept
    whole = SoftmaxRegressionTerms(Phi, L)
    for scale in (1.0, 0.01):
        f, g = blocked.value(scale * w)
        f0, g0 = whole.value(scale * w)
        np.testing.assert_allclose(f, f0, rtol=1e-12)
        np.testing.assert_allclose(g, g0, rtol=1e-11, atol=1e-11 * np.abs(g0).max())
        H, H0 = blocked.hessian(scale * w), whole.hessian(scale * w)
        np.testing.assert_allclose(H, H0, rtol=1e-11, atol=1e-12 * np.abs(H0).max())


def test_blocked_terms_are_bit_identical_for_any_thread_count():
    Phi, L, w = _problem(negligible=0.4, seed=3)
    results = []
    for n in (1, 2, 3):
        terms = BlockedSoftmaxTerms(_plan(Phi.shape[0], n), Phi, L)
        f, g = terms.value(w)
        results.append((f, g, terms.hessian(w)))
    for f, g, H in results[1:]:
        assert f == results[0][0]
        assert np.array_equal(g, results[0][1]) and np.array_equal(H, results[0][2])


def test_blocked_terms_without_rows_of_weight():
    Phi, L, w = _problem(N=5000)
    terms = BlockedSoftmaxTerms(_plan(5000, 2), Phi, np.zeros_like(L))
    assert terms.n_rows == 0 and terms.weight == 0.0
    f, g = terms.value(w)
    assert f == 0.0 and not g.any() and not terms.hessian(w).any()


@pytest.mark.parametrize('transitions', ['star', 'recurrent'])
def test_transition_probs_equal_the_components_probs(transitions):
    """The E-step's kernel on feature-major features against the component's own ``probs``
    (rows over several chunks and a ragged last one, logits spread over tens of nats)."""
    from star_ros.model.components.base import transitions_class
    rng = np.random.default_rng(5)
    K, d, N = 4, 6, 3 * softmaxkernels.CHUNK + 37
    comp = transitions_class(transitions)()
    arrays = {name: rng.normal(size=shape) * 4.0 for name, shape in comp.shapes(K, d).items()}
    phi = np.c_[rng.normal(size=(N, d - 1)), np.ones(N)]
    W = np.ascontiguousarray(comp.logit_weights(arrays), dtype=float).reshape(K * K, d)
    out = np.full((N, K, K), np.nan)
    softmaxkernels.transition_probs_rows(np.ascontiguousarray(phi.T), W, K, 0, N, out)
    np.testing.assert_allclose(out, comp.probs(arrays, phi), rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(out.sum(-1), 1.0, rtol=1e-14)
