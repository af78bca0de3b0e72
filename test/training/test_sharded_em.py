"""Sharded EM equals the single-process fit from the same start (local shards and a 2-worker
Dask cluster); shards read bags where they run."""
import numpy as np
import pytest

from star_ros.model import FeatureSpec, StarModel
from star_ros.training import EMShard, fit_sharded
from star_ros.training.shard import load_synthetic

SHARDS = [(1, 25, 60), (2, 15, 80), (3, 10, 40)]      # (seed, n_seq, T): uneven shards


def _data():
    return [t for args in SHARDS for t in load_synthetic(*args)[0]]


def _assert_same_fit(a, b, tol=1e-9):
    assert a.monitor_.n_iter == b.monitor_.n_iter
    for name, x in a.params_.arrays().items():
        y = b.params_.arrays()[name]
        np.testing.assert_allclose(x, y, rtol=tol, atol=tol, err_msg=name)
    np.testing.assert_allclose(a.monitor_.objective_history, b.monitor_.objective_history,
                               rtol=1e-12)
    np.testing.assert_allclose(a.training_summary_['phase_occupancy'],
                               b.training_summary_['phase_occupancy'], rtol=1e-9)


@pytest.mark.parametrize('transitions,dynamics', [('star', 'full'), ('arhmm', 'b_only'),
                                                  ('recurrent', 'full')])
def test_sharded_fit_equals_single_process_fit(transitions, dynamics):
    opts = dict(n_phases=3, transitions=transitions, dynamics=dynamics, random_state=0,
                max_iter=25)
    trajs = _data()
    start = StarModel(**opts).initial_parameters(trajs)
    single = StarModel(**opts).fit(trajs, init_params=start)
    shards = [EMShard('synthetic', args, StarModel(**opts).get_params()) for args in SHARDS]
    sharded = fit_sharded(StarModel(**opts), shards, init_params=start)
    assert single.monitor_.n_iter >= 3 and not sharded.monitor_.decreased
    _assert_same_fit(sharded, single)
    assert sharded.training_summary_['n_transitions'] == single.training_summary_['n_transitions']


def test_sharded_fit_with_nonlinear_features_equals_single_process_fit():
    """The shards compute the distance, abs and projection features of their own states;
    their sums standardize them as the single process does."""
    names = [f's{i}' for i in range(6)]
    spec = FeatureSpec.from_terms(['bias', 's0', {'norm': [names[:3], names[3:]]},
                                   {'abs': {'diff': ['s1', 's4']}},
                                   {'project': {'vector': names[:2], 'onto': names[2:4]}}], names)
    opts = dict(n_phases=3, transitions='star', dynamics='full', random_state=0, max_iter=15,
                features=spec)
    trajs = _data()
    start = StarModel(**opts).initial_parameters(trajs)
    assert start.feature_ops is not None and np.all(start.feature_scale[1:] != 1.0)
    single = StarModel(**opts).fit(trajs, init_params=start)
    shards = [EMShard('synthetic', args, StarModel(**opts).get_params()) for args in SHARDS]
    sharded = fit_sharded(StarModel(**opts), shards, init_params=start)
    assert single.monitor_.n_iter >= 3 and not sharded.monitor_.decreased
    _assert_same_fit(sharded, single)


def test_sharded_fit_initializes_itself():
    opts = dict(n_phases=3, random_state=0, max_iter=15)
    shards = [EMShard('synthetic', args, StarModel(**opts).get_params()) for args in SHARDS]
    m = fit_sharded(StarModel(**opts), shards)
    assert m.training_summary_['init'] == 'kmeans' and m.monitor_.n_iter >= 1
    h = np.array(m.monitor_.objective_history)
    assert np.all(np.diff(h) >= -1e-9 * np.abs(h).max())
    # the fitted model is an ordinary one
    assert np.isfinite(m.score(_data()[:3]))


def test_two_worker_dask_cluster_equals_single_process():
    pytest.importorskip('distributed')
    from star_ros.training.dask_cluster import connect, make_shards, worker_peak_memory
    opts = dict(n_phases=3, random_state=0, max_iter=25)
    trajs = _data()
    start = StarModel(**opts).initial_parameters(trajs)
    single = StarModel(**opts).fit(trajs, init_params=start)
    client = connect(workers=2)
    try:
        assert len(client.scheduler_info()['workers']) == 2
        shards = make_shards(client, 'synthetic', SHARDS, StarModel(**opts).get_params())
        sharded = fit_sharded(StarModel(**opts), shards, init_params=start)
        mem = worker_peak_memory(client)
    finally:
        client.close()
    _assert_same_fit(sharded, single)
    assert len(mem) == 2 and all(v > 0 for v in mem.values())


@pytest.mark.parametrize('init,max_samples,restarts', [('kmeans', 20000, 1), ('kmeans', 700, 1),
                                                       ('random', 20000, 2)])
def test_sharded_fit_starts_where_the_single_process_fit_starts(init, max_samples, restarts,
                                                                monkeypatch):
    """No init_params: the same data and seed give the same start and the same fit, also when
    the initialization runs on a random subset (few samples) and over restarts."""
    monkeypatch.setattr(StarModel, 'init_max_samples', max_samples)
    opts = dict(n_phases=3, init=init, random_state=5, max_iter=10, n_restarts=restarts)
    single = StarModel(**opts).fit(_data())
    shards = [EMShard('synthetic', args, StarModel(**opts).get_params()) for args in SHARDS]
    sharded = fit_sharded(StarModel(**opts), shards)
    for name, x in single.initial_params_.arrays().items():
        np.testing.assert_allclose(sharded.initial_params_.arrays()[name], x, rtol=1e-9,
                                   atol=1e-9, err_msg=name)
    _assert_same_fit(sharded, single)
    assert len(sharded.training_summary_['restart_objectives']) == restarts
    if init == 'random':          # a random start does not look at the order
        return
    # another global order is another start: the order is part of "the same data"
    order = [(s, i) for s in (2, 1, 0) for i in range(SHARDS[s][1])]
    other = fit_sharded(StarModel(**opts), shards, order=order)
    assert not np.allclose(other.initial_params_.B, single.initial_params_.B)
