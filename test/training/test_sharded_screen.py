"""The sharded trainer screens values as the single-process trainer does: the same robust
statistics (to the bit, from counts only), the same outliers, counts and one-line refusal,
in-process shards and a 2-worker Dask cluster alike."""
import numpy as np
import pytest

from ros_helpers import TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag
from star_ros.model import StarModel
from star_ros.training import EMShard
from star_ros.training.screening import _robust, screen_outliers
from star_ros.training.sharded_screen import (ShardValues, _robust_stats, drop_episodes,
                                              screen_shards)


class _Local:
    """ShardValues answering as an EMShard does (the methods the screen calls)."""

    def __init__(self, episodes):
        self.v = ShardValues(episodes)

    def screen_extent(self, what):
        return self.v.extent(what)

    def screen_count(self, what, thresholds, centre=None):
        return self.v.count_at_most(what, thresholds, centre)


@pytest.mark.parametrize('seed', range(6))
def test_order_statistics_from_counts_equal_numpy_to_the_bit(seed):
    """Median, 1 % / 99 % quantiles and MAD over shards: odd and even totals, ties, zeros of
    both signs, negative values, glitches near the float64 limits."""
    rng = np.random.default_rng(seed)
    n = 300 + seed                       # odd and even
    x = rng.normal(size=(n, 3)) * [1.0, 1e-3, 5.0]
    x[:, 1] = np.round(x[:, 1], 4)       # many ties
    x[rng.integers(0, n, 5), 0] = [-0.0, 0.0, 1e300, -1e300, 1e-310]
    x[rng.integers(0, n, 2), 2] = [np.finfo(float).max, 6e47]
    cuts = sorted(rng.choice(np.arange(1, n), 2, replace=False))
    shards = [_Local([(part, part[:0], np.arange(len(part)), 'b#0')])
              for part in np.split(x, cuts)]
    with np.errstate(over='ignore', invalid='ignore'):
        want = _robust(x)
    got = _robust_stats(shards, 'states')
    for w, g in zip(want, got):
        np.testing.assert_array_equal(g, w)


def _bags(tmp_path, glitch_at=((2, 10, 0, 1e6), (4, 3, 1, -7e5))):
    """5 tiny bags of one or two episodes, values glitched at (bag, step, state column)."""
    rng = np.random.default_rng(5)
    bags = []
    for b in range(5):
        eps = [tiny_episode(rng, T=30 + 5 * b) for _ in range(1 + b % 2)]
        for gb, t, j, v in glitch_at:
            if gb == b:
                eps[-1][0][t, j] = v
        bags.append(write_bag(tmp_path / f'bag{b}', tiny_stream(eps, Factory('rosbags')),
                              TINY_TYPES))
    return bags


def _shards(bags, spec, n=2):
    opts = StarModel(n_phases=2, random_state=0).get_params()
    groups = [[str(b) for b in bags[i::n]] for i in range(n)]
    return [EMShard('bags', (g, str(spec), 2), opts) for g in groups]


def _order(shards):
    from star_ros.training.dask_cluster import round_robin_order
    sizes = [s.sizes() for s in shards]
    return round_robin_order([[src['episodes'] for src in s['sources']] for s in sizes])


def test_in_process_shards_find_the_single_process_outliers(tmp_path, tiny_data):
    from star_ros.assembler import trajectories_from_bags
    from star_ros.nodes.trainer_checks import _describe
    from star_ros.taskspec import load_task_spec
    spec = load_task_spec(tiny_data['spec'])
    bags = _bags(tmp_path)
    episodes = trajectories_from_bags(bags, spec)
    describe = _describe(spec)
    single = screen_outliers(episodes, spec.state_names, spec.action_names, describe)
    shards = _shards(bags, tiny_data['spec'])
    order = _order(shards)
    sharded = screen_shards(shards, order, spec.state_names, spec.action_names, describe)
    assert single.count == 2 and single.per_dimension == {'x': 1, 'y': 1}
    assert sorted(single.episodes) == [3, 6]
    for field in ('count', 'per_dimension', 'episodes', 'examples'):
        assert getattr(sharded, field) == getattr(single, field), field
    # drop-episode: the shards then hold the single-process trajectories that are kept
    kept = [e for i, e in enumerate(episodes) if i not in single.episodes]
    shards, order = drop_episodes(shards, order, sorted(sharded.episodes))
    assert len(order) == len(kept)
    for (s, i), e in zip(order, kept):
        np.testing.assert_array_equal(shards[s].trajs[i][0], e.states)
        np.testing.assert_array_equal(shards[s].trajs[i][1], e.actions)


def _train(capsys, bags, spec, out, *extra):
    from star_ros.nodes import trainer
    rc = trainer.main([*map(str, bags), '--task', str(spec), '--phases', '2', '--out',
                       str(out), '--quiet', '--max-iter', '10', '--seed', '1', *extra])
    return rc, capsys.readouterr().err.strip().splitlines()


def test_the_two_worker_trainer_refuses_and_drops_as_one_process(tmp_path, tiny_data, capsys):
    pytest.importorskip('distributed')
    bags = _bags(tmp_path)
    spec = tiny_data['spec']
    rc1, err1 = _train(capsys, bags, spec, tmp_path / 'one.npz')
    rc2, err2 = _train(capsys, bags, spec, tmp_path / 'two.npz', '--workers', '2')
    assert rc1 == rc2 == 2 and len(err1) == 1 and err2 == err1, (err1, err2)
    assert '2 value(s) more than 20 robust spreads' in err1[0]
    assert 'x (topic hand_pose, field position.x) = 1e+06 at stamp' in err1[0]
    assert str(bags[2]) in err1[0] and not (tmp_path / 'two.npz').exists()
    # drop-episode: the same warning, and the same fit from the same episodes
    rc1, err1 = _train(capsys, bags, spec, tmp_path / 'one.npz', '--outliers', 'drop-episode',
                       '--no-align-labels')
    rc2, err2 = _train(capsys, bags, spec, tmp_path / 'two.npz', '--outliers', 'drop-episode',
                       '--workers', '2')
    assert rc1 == rc2 == 0 and err1 == err2 and '2 episode(s) dropped' in err1[0], (err1, err2)
    from star_ros.model import load_model
    one, two = load_model(tmp_path / 'one.npz'), load_model(tmp_path / 'two.npz')
    assert two.metadata_['n_transitions'] == one.metadata_['n_transitions']
    np.testing.assert_allclose(two.monitor_.history, one.monitor_.history, rtol=1e-12)
