"""The estimator's start-up wait (``wait_for_subscribers``): its inputs are subscribed once
``phase`` has enough matched subscriptions, or after ``wait_timeout`` s with a warning.

Why: the outputs are reliable and volatile, so an estimate published before a subscriber's
reader matched the ``phase`` writer is never sent to it.  A recorder started beside the
estimator (``sim_demo.launch.py``) lost the first 9 of 31 estimates of an episode this way
when the estimator started late (the simulator waits for the estimator's *input* readers,
which used to open before ``phase`` had matched the recorder).  The count is the writer's
own matched count; it says nothing about the reader's side of the match, so the reader
should be made after its writer was discovered (the recorder's ``auto`` mode does that).
"""
from __future__ import annotations

import time

__all__ = ['OutputWait', 'end_wait', 'install_when_heard']


class OutputWait:
    """``ready(now)`` -> (True once ``publisher`` has ``n`` matched subscriptions or the
    ``timeout`` is over, a warning line if it was the timeout, else '')."""

    def __init__(self, publisher, n: int, timeout: float, now: float):
        self.publisher, self.n = publisher, int(n)
        self.timeout, self.deadline = float(timeout), now + float(timeout)

    def ready(self, now: float) -> tuple[bool, str]:
        count = self.publisher.get_subscription_count() if self.n > 0 else 0
        if count >= self.n:
            return True, ''
        if now < self.deadline:
            return False, ''
        return True, (f'wait_for_subscribers: {count} of {self.n} subscription(s) of '
                      f'{self.publisher.topic_name} matched after {self.timeout:g} s '
                      f'(wait_timeout); subscribing to the inputs anyway: a subscriber that '
                      f'matches later misses the estimates published before')

    def describe(self) -> str:
        return (f'waiting for {self.n} matched subscription(s) of {self.publisher.topic_name} '
                f'(wait_for_subscribers, at most {self.timeout:g} s) before subscribing to '
                f'the inputs')


def install_when_heard(node) -> None:
    """The estimator ``node``'s inputs (``node._install(node.lm)``) now, or once ``phase``
    has ``wait_for_subscribers`` matched subscriptions (its ``tick`` calls :func:`end_wait`)."""
    node._wait = OutputWait(node.pubs['phase'], node.p['wait_for_subscribers'],
                            node.p['wait_timeout'], time.monotonic())
    if not end_wait(node, time.monotonic()):
        node.get_logger().info(node._wait.describe())


def end_wait(node, now: float) -> bool:
    """Install the inputs if the start-up wait is over (True then)."""
    ready, warning = node._wait.ready(now)
    if warning:
        node.get_logger().warning(warning)
    if ready:
        node._wait = None
        node._install(node.lm)
    return ready
