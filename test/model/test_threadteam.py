"""The team of threads (model/threadteam.py): results in item order, a worker's exception
raised in the caller, a map inside a map and maps from two threads at once run without
waiting on each other, a closed team runs in the caller's thread."""
import threading

import pytest

from star_ros.model.threadteam import ThreadTeam


@pytest.fixture
def team():
    t = ThreadTeam(3)
    yield t
    t.close()


def test_results_come_in_item_order_and_the_items_are_split_over_the_threads(team):
    seen = []

    def fn(x):
        seen.append(threading.get_ident())
        return x * x
    assert team.map(fn, list(range(10))) == [x * x for x in range(10)]
    assert len(set(seen)) == 3


def test_a_workers_exception_is_raised_in_the_caller_and_the_team_still_works(team):
    def fn(x):
        if x == 9:                     # the last run: a worker's
            raise KeyError('item 9')
        return x
    with pytest.raises(KeyError, match='item 9'):
        team.map(fn, list(range(10)))
    assert team.map(lambda x: -x, [1, 2, 3]) == [-1, -2, -3]


def test_a_map_inside_a_map_runs_in_its_own_thread(team):
    def outer(x):
        return sum(team.map(lambda y: x * y, [1, 2, 3]))
    assert team.map(outer, [1, 2, 3, 4]) == [6, 12, 18, 24]


def test_a_map_while_another_holds_the_team_runs_without_waiting_for_it(team):
    """Map A's items wait until map B (from this thread, while A holds the workers) is done:
    B runs in its own thread instead of queueing behind A (which would never finish)."""
    b_done = threading.Event()
    out = {}

    def a_item(x):
        return b_done.wait(timeout=10) and x + 1

    a = threading.Thread(target=lambda: out.update(a=team.map(a_item, [0, 1, 2])))
    a.start()
    while not team._busy.locked():
        pass
    out['b'] = team.map(lambda x: x + 1, [10, 20])
    b_done.set()
    a.join(timeout=10)
    assert out == {'a': [1, 2, 3], 'b': [11, 21]}


def test_a_closed_team_maps_in_the_callers_thread():
    t = ThreadTeam(2)
    t.close()
    me = threading.get_ident()
    assert t.map(lambda x: threading.get_ident() == me, [1, 2, 3]) == [True, True, True]
