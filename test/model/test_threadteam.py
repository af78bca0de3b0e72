"""The team of threads (model/threadteam.py), with the hand-off that sleeps on locks and
with the one that polls first: results in item order, a worker's exception raised in the
caller, a map inside a map and maps from two threads at once run without waiting on each
other, a closed team runs in the caller's thread; a polling worker that fell asleep still
takes its next run; when teams poll."""
import threading
import time

import pytest

from star_ros.model import threadteam
from star_ros.model.threadteam import ThreadTeam


@pytest.fixture(params=[False, True], ids=['sleeping', 'polling'])
def team(request):
    t = ThreadTeam(3, poll=request.param)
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


def _within(seconds, fn):
    """fn() in a thread; its result, or a failure if it has not returned in ``seconds``
    (a lost hand-off hangs instead of raising)."""
    out = []
    th = threading.Thread(target=lambda: out.append(fn()), daemon=True)
    th.start()
    th.join(seconds)
    assert out, f'no result within {seconds} s: a hand-off was lost'
    return out[0]


def test_every_run_is_handed_over_once_through_many_maps_back_to_back():
    t = ThreadTeam(2, poll=True)
    calls = []
    try:
        for i in range(300):
            assert _within(10, lambda: t.map(lambda x: calls.append(x) or x + i,
                                             [0, 1])) == [i, i + 1]
    finally:
        t.close()
    assert sorted(calls) == [0] * 300 + [1] * 300


def test_a_polling_worker_that_fell_asleep_takes_its_next_run():
    t = ThreadTeam(2, poll=True)
    me = threading.get_ident()
    try:
        assert t.map(lambda x: x, [1, 2]) == [1, 2]
        time.sleep(5 * threadteam.WORKER_POLL_S)          # past its polling: on its lock
        ids = _within(10, lambda: t.map(lambda x: threading.get_ident(), [1, 2]))
        assert ids[1] != me                               # the worker ran the second item
    finally:
        t.close()


def test_teams_poll_unless_told_passive_or_oversubscribed(monkeypatch):
    monkeypatch.setattr(threadteam.os, 'sched_getaffinity', lambda pid: {0, 1}, raising=False)
    monkeypatch.delenv('OMP_WAIT_POLICY', raising=False)
    assert threadteam.polling_allowed(2)
    assert not threadteam.polling_allowed(3)              # more threads than cores
    monkeypatch.setenv('OMP_WAIT_POLICY', 'Passive')
    assert not threadteam.polling_allowed(2)
    t = ThreadTeam(2)
    try:
        assert not t.poll and t.map(lambda x: -x, [1, 2]) == [-1, -2]
    finally:
        t.close()
