"""The GIL-free poll (model/spinwait.py): it sees a store another thread makes, gives up
after its polls when none comes, and makes its own store first."""
import threading
import time

import numpy as np

from star_ros.model.spinwait import poll_until_changed, polls_per_second


def test_a_poll_sees_the_store_of_another_thread_and_returns_at_once():
    flags = np.zeros(16, np.int64)
    budget = int(polls_per_second() * 20.0)               # ~20 s of polling at most
    stored = []

    def other():
        time.sleep(0.05)
        stored.append(time.perf_counter())
        poll_until_changed(flags, 8, 7, 0, 0, 0)          # flags[8] = 7, then no polls

    th = threading.Thread(target=other)
    th.start()
    assert poll_until_changed(flags, -1, 0, 8, 0, budget)
    seen = time.perf_counter()
    th.join()
    assert flags[8] == 7 and flags[0] == 0
    assert seen - stored[0] < 5.0                         # not the end of the budget


def test_a_poll_with_no_store_gives_up_after_its_polls():
    flags = np.zeros(16, np.int64)
    assert not poll_until_changed(flags, -1, 0, 0, 0, 1000)
    assert poll_until_changed(flags, -1, 0, 0, 3, 1000)   # already not 3: True at once


def test_the_poll_stores_before_it_waits():
    flags = np.zeros(16, np.int64)
    assert not poll_until_changed(flags, 8, 5, 0, 0, 10)
    assert flags[8] == 5
    assert polls_per_second() > 1e5
