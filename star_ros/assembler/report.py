"""The :class:`~star_ros.assembler.Assembler`'s counters (:class:`Counts`) and their words:
:func:`assembler_stats` (``Assembler.stats``) and :func:`assembler_hints` (``Assembler.hints``).
No rclpy.
"""
from __future__ import annotations

from collections import Counter

__all__ = ['Counts', 'MESSAGE_REASONS', 'assembler_hints', 'assembler_stats']

MESSAGE_REASONS = ('missing_joint', 'wrong_size', 'non_finite', 'out_of_order', 'zero_stamp',
                   'bad_quaternion', 'bad_message', 'stamp_jump', 'frame_mismatch')


class Counts:
    """What was skipped and why: messages by reason and by (topic, reason), dropped steps by
    reason, valid messages by topic, and the last detail text of each reason."""

    def __init__(self):
        self.skipped: Counter = Counter()
        self.skipped_by_topic: Counter = Counter()
        self.dropped_steps: Counter = Counter()
        self.received: Counter = Counter()
        self.lost_messages: Counter = Counter()     # topic -> reported lost (middleware)
        self.sequence_gaps: Counter = Counter()     # topic -> missing by sequence numbers
        self.last_detail: dict[str, str] = {}
        self.first_detail: dict[str, str] = {}

    def count(self, topic: str, reason: str, detail: str = '') -> None:
        """One message on ``topic`` skipped for ``reason``."""
        self.skipped[reason] += 1
        self.skipped_by_topic[(topic, reason)] += 1
        if detail:
            self.last_detail[reason] = f'{topic}: {detail}'
            self.first_detail.setdefault(reason, self.last_detail[reason])


def assembler_stats(asm) -> dict:
    """The counters of an Assembler as a plain dict (``Assembler.stats``)."""
    return {
        'steps': asm.steps_out,
        'skipped_messages': dict(asm.skipped),
        'skipped_by_topic': {f'{t}:{r}': n for (t, r), n in asm.skipped_by_topic.items()},
        'dropped_steps': dict(asm.dropped_steps),
        'received': dict(asm.received),
        'missed_steps': asm.missed_steps,
        'loss_gaps': asm.loss_gaps,
        'lost_messages': dict(asm.lost_messages),
        'sequence_gaps': dict(asm.sequence_gaps),
        'jumps_back': asm.jumps_back,
        'resets': asm.resets,
        'frame_mismatches': dict(asm.frame_mismatches),
        'episode_markers': asm.episode_markers,
    }


def assembler_hints(asm) -> list[str]:
    """Likely misconfigurations of an Assembler's inputs, in words (``Assembler.hints``)."""
    hints = []
    for topic in asm.spec.topics:
        bad = sum(n for (t, _), n in asm.skipped_by_topic.items() if t == topic)
        if asm.received[topic] == 0 and bad == 0:
            hints.append(f'no message on {topic} yet')
        elif asm.received[topic] == 0:
            reasons = sorted(r for (t, r) in asm.skipped_by_topic if t == topic)
            hints.append(f'every message on {topic} was rejected ({", ".join(reasons)})')
        reader = asm._readers[topic]
        if reader.missing_joints:
            hints.append(f'{topic} lacks joint(s) {", ".join(sorted(reader.missing_joints)[:5])}')
        if asm.skipped_by_topic[(topic, 'zero_stamp')]:
            hints.append(f'{topic} has zero header stamps (the publisher does not stamp)')
        jumps = asm.skipped_by_topic[(topic, 'stamp_jump')]
        if jumps:
            hints.append(f'{jumps} message(s) on {topic} stamped negative or more than '
                         f'{asm.spec.episode_gap} s away from the other topics (a second '
                         f'publisher on another clock? wall time instead of sim time?)')
    for reason, n in asm.dropped_steps.most_common(3):
        if reason.startswith('no_match:'):
            hints.append(f'{n} steps had no {reason[9:]} message within '
                         f'{asm.spec.tolerance} s (stamps from different clocks? '
                         f'tolerance too small?)')
    hints += asm.frames.hints()
    if asm.missed_steps:
        what = (f'gaps in the {asm.trigger} stamps' if asm.trigger
                else 'grid times without any message')
        hints.append(f'{asm.missed_steps} steps missed ({what}, against a '
                     f'{(asm.step_ns or 0) / 1e9:g} s step): messages lost before they '
                     f'reached the node, or a publisher that skipped steps')
    if asm.loss_gaps:
        hints.append(f'{asm.loss_gaps} gap(s) longer than {asm.spec.episode_gap} s taken as '
                     f'losses, not episode starts (the other topics kept coming, or the '
                     f'middleware reported lost messages or sequence gaps)')
    if asm.jumps_back:
        hints.append(f'the stamps went back {asm.jumps_back} time(s) (a clock stepped back, '
                     f'a bag played again, a simulator reset)')
    return hints
