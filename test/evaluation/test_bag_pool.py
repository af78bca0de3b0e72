"""The trainer's bag reading (evaluation/bag_pool.py): the pooled read gives the serial read's
trajectories in bag order and its first error; the progress bar draws only on a terminal;
--threads reaches the model and is checked."""
import io

import numpy as np
import pytest

from ros_helpers import TINY_TYPES, Factory, tiny_episode, tiny_stream, write_bag
from star_ros.nodes import trainer
from star_ros.evaluation import bag_pool as trainer_bags
from star_ros.taskspec import load_task_spec


class _Tty(io.StringIO):
    def isatty(self):
        return True


def _bags(d, n):
    rng = np.random.default_rng(5)
    return [write_bag(d / f'b{i}', tiny_stream([tiny_episode(rng, T=20 + 3 * i)],
                                               Factory('rosbags')), TINY_TYPES)
            for i in range(n)]


def _read(bags, spec, jobs):
    return list(trainer_bags.read_bags(bags, str(spec), 2, False, jobs))


@pytest.mark.slow
def test_pooled_read_equals_serial_read_in_bag_order(tiny_data, tmp_path, monkeypatch):
    monkeypatch.setattr(trainer_bags, 'POOL_MIN_BAGS', 2)
    monkeypatch.setattr(trainer_bags, 'POOL_MIN_BYTES', 0)
    bags = _bags(tmp_path, 4) + [tmp_path / 'missing_bag']
    serial, pooled = _read(bags, tiny_data['spec'], 1), _read(bags, tiny_data['spec'], 2)
    assert [r[0] for r in pooled] == bags
    for (_, e1, s1), (_, e2, s2) in zip(serial[:4], pooled[:4]):
        assert [e.T for e in e1] == [e.T for e in e2] and s1 == s2
        assert all(np.array_equal(a.states, b.states) for a, b in zip(e1, e2))
    assert [e.T for _, eps, _ in pooled[:4] for e in eps] == [20, 23, 26, 29]
    assert pooled[4][1] is None and pooled[4][2] == serial[4][2]
    assert 'missing_bag: no such bag' in pooled[4][2]


def test_progress_bar_draws_on_a_terminal_only():
    tty, log = _Tty(), io.StringIO()
    clock = iter(np.arange(0.0, 10.0, 0.5)).__next__
    bar = trainer_bags.ProgressBar('reading', 3, stream=tty, clock=clock)
    plain = trainer_bags.ProgressBar('reading', 3, stream=log)
    quiet = trainer_bags.ProgressBar('reading', 3, quiet=True, stream=_Tty())
    for b in (bar, plain, quiet):
        b.update()
        b.note('bag0: 1 episode(s)')
        b.update(2)
        b.close()
    assert '\rreading 3/3 [' in tty.getvalue() and 'bag0: 1 episode(s)\n' in tty.getvalue()
    assert log.getvalue() == 'bag0: 1 episode(s)\n'              # a log keeps its lines
    assert quiet.stream.getvalue() == ''


def test_threads_option_reaches_the_model_and_is_checked(tiny_data, tmp_path, capsys):
    out = tmp_path / 'm.npz'
    args = trainer.build_parser().parse_args([str(tiny_data['bag']), '--task',
                                              str(tiny_data['spec']), '--out', str(out),
                                              '--threads', '2'])
    model = trainer._new_model(args, load_task_spec(tiny_data['spec']))[0]
    assert model.n_threads == 2
    rc = trainer.main([str(tiny_data['bag']), '--task', str(tiny_data['spec']), '--out',
                       str(out), '--threads', '-1'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == ['trainer: error: --threads must be >= 0 (0: all available '
                               'cores), not -1']
