"""The dynamics' feature-major kernels (model/dynamicskernels.py) against the row-major
functions of components/dynamics.py they stand for on the blocked path."""
import numpy as np

from star_ros.model import dynamicskernels, synthetic
from star_ros.model.components.dynamics import (GaussianDynamics, emission_log_likelihoods,
                                                emission_regressors, emission_whitening)

N_ROWS = 3 * dynamicskernels.CHUNK + 101       # several chunks and a ragged last one


def test_emission_log_densities_equal_the_batch_emissions():
    p = synthetic.make_params(n=4, m=2, K=3, dynamics='full', noise=1e-2, rng=0)
    rng = np.random.default_rng(1)
    s, a, s1 = (rng.normal(size=(N_ROWS, 4)), rng.normal(size=(N_ROWS, 2)),
                rng.normal(size=(N_ROWS, 4)))
    G, logc = emission_whitening(p)
    JT = np.ascontiguousarray(emission_regressors(s, a, s1).T)
    out = np.full((N_ROWS, 3), np.nan)
    dynamicskernels.emission_log_density_rows(JT, G, logc, 4, 0, N_ROWS, out)
    np.testing.assert_allclose(out, emission_log_likelihoods(p, s, a, s1), rtol=1e-12)
    part = np.full((N_ROWS, 3), np.nan)              # a row range writes those rows alone
    dynamicskernels.emission_log_density_rows(JT, G, logc, 4, 700, 1200, part)
    assert np.array_equal(part[700:1200], out[700:1200])
    assert np.isnan(part[:700]).all() and np.isnan(part[1200:]).all()


def test_weighted_moments_by_blocks_equal_the_row_major_moments():
    rng = np.random.default_rng(2)
    XY = np.asfortranarray(rng.normal(size=(N_ROWS, 9)))
    gamma = rng.dirichlet(np.ones(3), N_ROWS)
    gamma[::7] = [1.0, 0.0, 0.0]                          # rows of no weight for two phases
    bounds = np.array([0, 600, 1300, N_ROWS])           # blocks of several chunks
    phases = np.array([2, 0])
    parts = np.full((3, 2, 9, 9), np.nan)
    dynamicskernels.weighted_moments_blocks(np.ascontiguousarray(XY.T), gamma, phases,
                                            bounds, 0, 3, parts)
    for b in range(3):
        rows = slice(bounds[b], bounds[b + 1])
        for i, k in enumerate(phases):
            ref = GaussianDynamics.weighted_moment(XY[rows], gamma[rows, k])
            np.testing.assert_allclose(parts[b, i], ref, rtol=1e-12, atol=1e-12)
            assert np.array_equal(parts[b, i], parts[b, i].T)
