"""EM on several threads (model/parallel.py, blocked.py, rangekernels.py): every thread count
gives the same fit to the bit, the fit of the single-block path to 1e-12, and the thread
option is honoured."""
import threading

import numpy as np
import pytest

from star_ros.model import StarModel, hmm, parallel, rangekernels, synthetic
from star_ros.model.data import as_trajectories, pack


def _ragged(n_seq=40, T=100, seed=1):
    """STAR trajectories of lengths 20..T (ragged: the packed blocks shrink over time)."""
    p = synthetic.make_params(n=4, m=2, K=3, dynamics='full', noise=1e-2, rng=0)
    trajs, _ = synthetic.sample_dataset(p, n_seq, T, rng=seed)
    lengths = np.random.default_rng(seed).integers(20, T + 1, n_seq)
    return [(s[:L + 1], a[:L]) for (s, a), L in zip(trajs, lengths)]


@pytest.fixture
def small_blocks(monkeypatch):
    """Blocks of at most 256 rows: the ~2,400-row test data make 16 of them."""
    monkeypatch.setattr(parallel, 'BLOCK_ROWS', 256)
    monkeypatch.setattr(parallel, 'MIN_BLOCK_ROWS', 64)


def _fit(trajs, transitions='star', max_iter=15, **kw):
    return StarModel(3, transitions=transitions, random_state=0, max_iter=max_iter,
                     **kw).fit(trajs)


def _same(a: StarModel, b: StarModel):
    pa, pb = a.params_.arrays(), b.params_.arrays()
    return all(np.array_equal(pa[k], pb[k]) for k in pa) and \
        a.monitor_.history == b.monitor_.history


@pytest.mark.parametrize('transitions', ['star', 'arhmm', 'recurrent'])
def test_thread_counts_give_bit_identical_fits(small_blocks, transitions):
    trajs = _ragged()
    one = _fit(trajs, transitions, n_threads=1)
    assert one.monitor_.n_iter >= 3
    for n in (2, 3):
        assert _same(one, _fit(trajs, transitions, n_threads=n)), n


def test_many_sequences_give_bit_identical_fits(small_blocks):
    """160 sequences: the initial-phase regression has rows enough for blocks of its own."""
    trajs = _ragged(n_seq=160, T=30)
    assert len(parallel.row_blocks(len(trajs))) > 1
    one = _fit(trajs, n_threads=1)
    assert one.monitor_.n_iter >= 3
    for n in (2, 3):
        assert _same(one, _fit(trajs, n_threads=n)), n


@pytest.mark.parametrize('transitions', ['star', 'arhmm'])
def test_blocked_fit_equals_single_block_fit_to_1e12(small_blocks, monkeypatch, transitions):
    trajs = _ragged()
    blocked = _fit(trajs, transitions, n_threads=2)
    monkeypatch.setattr(parallel, 'MIN_BLOCK_ROWS', 10 ** 9)  # one block: em.py's own path
    single = _fit(trajs, transitions, n_threads=2)
    assert blocked.monitor_.n_iter == single.monitor_.n_iter
    pa, pb = blocked.params_.arrays(), single.params_.arrays()
    for k in pa:
        np.testing.assert_allclose(pa[k], pb[k], rtol=1e-12, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(blocked.monitor_.history, single.monitor_.history, rtol=1e-12)


def test_range_smoother_equals_the_whole_batch_smoother():
    """The smoother over ranges of sequences writes what the one-call smoother returns."""
    model = _fit(_ragged(n_seq=12, T=60), max_iter=3)
    batch = pack(as_trajectories(_ragged(n_seq=12, T=60, seed=3)))
    from star_ros.model import inference as inf
    S = batch.n_seq
    log_E = inf.emission_log_likelihoods(model.params_, batch.states, batch.actions,
                                         batch.next_states)
    log_pi = inf.initial_log_probs(model.params_, batch.states[:S])
    trans = inf.transition_probs(model.params_, batch.states[S:])
    ref = hmm.posterior(batch, log_pi, trans, log_E)
    N, K = log_E.shape
    E, row_max = np.empty((N, K)), np.empty(N)
    for a in range(0, N, 50):                                   # emissions by row blocks
        rangekernels.shifted_exp_into(log_E[a:a + 50], E[a:a + 50], row_max[a:a + 50])
    out = dict(alpha=np.empty((N, K)), scale=np.empty(N), vsum=np.empty(N),
               beta=np.ones((N, K)), ll=np.empty(S), gamma=np.empty((N, K)),
               xi=np.empty((K, N - S, K)))
    fn = rangekernels.posterior_range(K)
    for r0, r1 in ((0, 1), (1, 5), (5, 12)):
        assert fn(batch.batch_sizes, batch.offsets, S, log_pi, E, row_max, trans, False, r0, r1,
                  *out.values())
    assert np.array_equal(out['gamma'], ref.gamma)
    assert np.array_equal(out['xi'].transpose(1, 0, 2), ref.xi)
    assert np.array_equal(out['ll'], ref.log_likelihood)
    assert np.array_equal(out['alpha'], ref.alpha)


def test_n_threads_is_honoured(small_blocks, monkeypatch):
    trajs = _ragged()
    seen = set()
    map_ = parallel.ThreadTeam.map

    def spy(self, fn, items):
        return map_(self, lambda x: (seen.add(threading.get_ident()), fn(x))[1], items)
    monkeypatch.setattr(parallel.ThreadTeam, 'map', spy)
    model = StarModel(3, random_state=0, max_iter=2, n_threads=2)
    assert model.em_problem(pack(as_trajectories(trajs))).parallel.n_threads == 2
    model.fit(trajs)
    assert len(seen) == 2
    seen.clear()
    StarModel(3, random_state=0, max_iter=2, n_threads=1).fit(trajs)
    assert seen == {threading.get_ident()}


def test_default_threads_are_the_available_cores_within_the_limits(monkeypatch):
    for var in parallel.THREAD_LIMIT_VARS:
        monkeypatch.delenv(var, raising=False)
    cores = len(__import__('os').sched_getaffinity(0))
    assert parallel.resolve_threads(None) == parallel.resolve_threads(0) == cores
    monkeypatch.setenv('OMP_NUM_THREADS', '1')
    assert parallel.resolve_threads(None) == 1
    assert parallel.resolve_threads(3) == 3                     # an explicit count wins


def test_negative_thread_count_is_refused():
    with pytest.raises(ValueError, match='n_threads'):
        StarModel(3, n_threads=-1)


def test_one_block_batches_take_the_single_block_path(monkeypatch):
    batch = pack(as_trajectories(_ragged(n_seq=5, T=30)))
    assert parallel.plan_for(batch, 2) is None
    monkeypatch.setattr(parallel, 'MIN_BLOCK_ROWS', 16)
    assert parallel.plan_for(batch, 2).n_threads == 2


def test_row_blocks_are_fixed_by_the_row_count_and_cover_the_rows():
    assert parallel.row_blocks(100_000) == parallel.row_blocks(100_000)
    for n_rows, count in ((100_000, 16), (1_000_000, 128), (10_000, 4), (3_000, 1)):
        blocks = parallel.row_blocks(n_rows)
        assert len(blocks) == count, n_rows
        assert blocks[0][0] == 0 and blocks[-1][1] == n_rows
        assert all(a[1] == b[0] for a, b in zip(blocks[:-1], blocks[1:]))


def test_a_process_between_fits_has_one_thread_again(small_blocks):
    """The teams' threads stop when the fit returns (code that forks only single-threaded
    processes, like the simulator's dataset, still forks after a fit)."""
    before = threading.active_count()
    seen = []
    model = StarModel(3, random_state=0, max_iter=2, n_threads=2)
    model.fit(_ragged(), callback=lambda it, ll: seen.append(threading.active_count()))
    assert max(seen) > before                  # the team's thread ran during the fit
    assert threading.active_count() == before


def test_sums_over_rows_by_blocks_equal_numpys():
    """parallel.sum_rows: X.sum(0) itself without a plan; under one, the blocks' products
    with ones, the same for any thread count and equal to X.sum(0) to 1e-12 (the E-step's
    pair marginals as a view of their source-major array, occupancies, a column)."""
    from types import SimpleNamespace
    rng = np.random.default_rng(4)
    N = 30_000
    xs = rng.random((3, N, 3))
    arrays = [xs.transpose(1, 0, 2), rng.random((N, 4)), rng.random(N)]
    for X in arrays:
        assert np.array_equal(parallel.sum_rows(X), X.sum(0))
    batch = SimpleNamespace(n_samples=N, n_seq=1, lengths=np.array([N]), order=np.array([0]))
    sums = []
    for n in (1, 2, 3):
        with parallel.active(parallel.EMPlan(batch, n)):
            sums.append([parallel.sum_rows(X) for X in arrays])
    for X, one, two, three in zip(arrays, *sums):
        np.testing.assert_allclose(one, X.sum(0), rtol=1e-12)
        assert np.array_equal(one, two) and np.array_equal(one, three)


def test_feature_major_copies_are_kept_for_the_arrays_used_last():
    """EMPlan.feature_major: the same memory gives the same copy (the K regressions of an
    M-step, the M-steps of a fit); the least recently used of more arrays than it keeps is
    dropped, one used every iteration stays (the sticky prior's new rows each M-step)."""
    from types import SimpleNamespace
    batch = SimpleNamespace(n_samples=10_000, n_seq=1, lengths=np.array([10_000]),
                            order=np.array([0]))
    plan = parallel.EMPlan(batch, 2)
    rng = np.random.default_rng(0)
    phi, joint = rng.random((5000, 4)), rng.random((5000, 7))
    first = plan.feature_major(phi[10:])
    assert np.array_equal(first, phi[10:].T) and first.flags.c_contiguous
    assert plan.feature_major(phi[10:]) is first              # a new view of the same rows
    assert plan.feature_major(phi[:10]) is not first
    kept_joint = plan.feature_major(joint)
    for _ in range(3 * parallel.FEATURE_MAJOR_KEPT):          # iterations: new rows each time
        assert plan.feature_major(joint) is kept_joint
        assert plan.feature_major(phi[10:]) is first
        fresh = rng.random((5000, 4))
        assert np.array_equal(plan.feature_major(fresh), fresh.T)


#: dynamics groups on the 4 states of ``_ragged``: one switching row among shared and
#: observed ones (the segmentation looks at the switching rows alone)
GROUPS = [{'name': 'robot', 'states': [0, 1], 'across_phases': 'shared'},
          {'name': 'object', 'states': [2], 'across_phases': 'switching', 'dynamics': 'full'},
          {'name': 'sensor', 'states': [3], 'across_phases': 'observed'}]


@pytest.mark.parametrize('groups', [None, GROUPS], ids=['every row switches', 'groups'])
def test_the_initial_segmentations_densities_by_blocks_equal_the_one_piece_ones(small_blocks,
                                                                                groups):
    """The hard EM of the initialization scores a segmentation with each phase's regression:
    by row blocks in threads on a blocked problem (the phases' moments in one pass, the
    densities by the emission kernel), one phase at a time otherwise: the same to 1e-12,
    and the same bits for any thread count."""
    kw = {} if groups is None else dict(dynamics='b_only', dynamics_groups=groups)
    batch = pack(as_trajectories(_ragged()))
    probs = {n: StarModel(3, random_state=0, n_threads=n, **kw).em_problem(batch)
             for n in (1, 2)}
    assert probs[1].parallel is not None
    labels = np.random.default_rng(0).integers(0, 3, batch.n_samples)
    gamma = np.eye(3)[labels]
    rows = probs[1].dyn.switching_rows(probs[1].dd.Y.shape[1])
    assert rows.size == (4 if groups is None else 1)
    one_piece = probs[1]._segment_log_densities(gamma, rows)
    blocked = {n: p._blocked_segment_log_densities(gamma, rows) for n, p in probs.items()}
    assert np.array_equal(blocked[1], blocked[2])
    np.testing.assert_allclose(blocked[1], one_piece, rtol=1e-12, atol=1e-12)
