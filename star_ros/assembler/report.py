"""Counters in words: :meth:`stats` and :meth:`hints` of the :class:`~star_ros.assembler.Assembler`.
No rclpy.  A mixin over the counters set up in ``Assembler.__init__``.
"""
from __future__ import annotations

__all__ = ['AssemblerReport']


class AssemblerReport:
    """The Assembler's counters as a dict and as likely misconfigurations (mixin)."""

    # -- reporting -----------------------------------------------------------------------
    def stats(self) -> dict:
        return {
            'steps': self.steps_out,
            'skipped_messages': dict(self.skipped),
            'skipped_by_topic': {f'{t}:{r}': n for (t, r), n in self.skipped_by_topic.items()},
            'dropped_steps': dict(self.dropped_steps),
            'received': dict(self.received),
            'missed_steps': self.missed_steps,
            'resets': self.resets,
            'frame_mismatches': dict(self.frame_mismatches),
            'episode_markers': self.episode_markers,
        }

    def hints(self) -> list[str]:
        """Likely misconfigurations, in words (for diagnostics and error messages)."""
        hints = []
        for topic in self.spec.topics:
            bad = sum(n for (t, _), n in self.skipped_by_topic.items() if t == topic)
            if self.received[topic] == 0 and bad == 0:
                hints.append(f'no message on {topic} yet')
            elif self.received[topic] == 0:
                reasons = sorted(r for (t, r) in self.skipped_by_topic if t == topic)
                hints.append(f'every message on {topic} was rejected ({", ".join(reasons)})')
            reader = self._readers[topic]
            if reader.missing_joints:
                hints.append(f'{topic} lacks joint(s) {", ".join(sorted(reader.missing_joints)[:5])}')
            if self.skipped_by_topic[(topic, 'zero_stamp')]:
                hints.append(f'{topic} has zero header stamps (the publisher does not stamp)')
            jumps = self.skipped_by_topic[(topic, 'stamp_jump')]
            if jumps:
                hints.append(f'{jumps} message(s) on {topic} stamped negative or more than '
                             f'{self.spec.episode_gap} s away from the other topics (a second '
                             f'publisher on another clock? wall time instead of sim time?)')
        for reason, n in self.dropped_steps.most_common(3):
            if reason.startswith('no_match:'):
                hints.append(f'{n} steps had no {reason[9:]} message within '
                             f'{self.spec.tolerance} s (stamps from different clocks? '
                             f'tolerance too small?)')
        hints += self.frame_hints()
        if self.missed_steps:
            what = (f'gaps in the {self.trigger} stamps' if self.trigger
                    else 'grid times without any message')
            hints.append(f'{self.missed_steps} steps missed ({what}, against a '
                         f'{(self.step_ns or 0) / 1e9:g} s step): messages lost before they '
                         f'reached the node, or a publisher that skipped steps')
        return hints
