"""Messages lost before the estimator, counted by their DDS publication sequence numbers.

Fast DDS reports messages lost on the wire (the ``message_lost`` event) but not those a full
reader queue drops (KEEP_LAST replaces its oldest message), and a lost stretch longer than
``episode_gap`` on every topic looks like an episode boundary in the stamps.  The publication
sequence number of each message (rclpy's message info) tells them apart: the messages
missing between two numbers of one writer are the ones not received in between.

* ``executor: single_threaded``: every callback gets its message info (:func:`with_info`).
* ``executor: events`` (rclpy's EventsExecutor, the default): callbacks get no message info,
  so after each message the executor hands over, the next one waiting on that subscription
  is taken here with its info (``take_message``) and handled right after it
  (:func:`with_drain`).  A full queue can only drop messages while messages wait, and then
  at least every other message carries its number; the messages handed over without one
  are counted, so the count between two known numbers stays exact.  While the queue is
  empty after every message nothing can overflow, and the next number taken settles what
  happened meanwhile.

Only while the topic has one publisher (numbers are per writer); the messages before the
first one received are not counted (a subscriber that joins late misses them by design).
Under the EventsExecutor the first number comes with the first backlog: if the queue
overflowed before it (a stall in the node's first busy callback), there is no earlier number
to compare with, so a gap longer than ``episode_gap`` at that first backlog is taken as a
loss (counted from the stamps), not an episode boundary.
"""
from __future__ import annotations

__all__ = ['SequenceCount', 'with_drain', 'with_info']


class SequenceCount:
    """The sequence accounting of one topic: ``note_gap(n)`` gets each gap of ``n > 0``
    messages, ``flag()`` marks a gap again (see :func:`with_drain`); ``publishers()``
    is the topic's matched publisher count."""

    def __init__(self, note_gap, flag, publishers):
        self.note_gap, self.flag, self.publishers = note_gap, flag, publishers
        self.last = None          # the last publication sequence number seen
        self.unnumbered = 0       # messages received since, without a number
        self.first = False        # the last number taken was the first: nothing to compare

    def numbered(self, info) -> int:
        """A message with its info: the messages missing before it (0 if none or unknown)."""
        seq = info.get('publication_sequence_number')
        if seq is None or not 0 < seq < 1 << 63:         # not supported by the rmw
            self.unnumbered += 1
            return 0
        prev, skipped = self.last, self.unnumbered
        self.last, self.unnumbered = seq, 0
        self.first = prev is None
        lost = seq - prev - 1 - skipped if prev is not None else 0
        if lost > 0 and self.publishers() == 1:
            self.note_gap(lost)
            return lost
        return 0


def with_info(count: SequenceCount, cb):
    """``cb(msg)`` as a callback taking the message info (single_threaded executor)."""
    def cb_info(msg, info):
        count.numbered(info)
        cb(msg)
    return cb_info


def with_drain(count: SequenceCount, cb, subscription):
    """``cb(msg)`` for the EventsExecutor: the message it hands over, then the next one
    waiting, taken with its info.  ``subscription()`` is the rclpy subscription."""
    def cb_events(msg):
        sub = subscription()
        taken = sub.handle.take_message(sub.msg_type, sub.raw) if sub is not None else None
        count.unnumbered += 1                  # msg, received without its number
        lost = count.numbered(taken[1]) if taken is not None else 0
        # messages wait (a queue may have overflowed) and no number came before to compare
        # with (the first backlog since start): a long gap here is taken as a loss
        unsure = taken is not None and count.first
        if unsure:
            count.flag()
        cb(msg)
        if taken is not None:
            if lost or unsure:
                count.flag()                   # the gap may lie after msg: before this one
            cb(taken[0])
    return cb_events
