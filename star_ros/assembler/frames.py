"""Frame checks of the :class:`~star_ros.assembler.Assembler`'s inputs.  No rclpy.

A topic declared with ``frame: NAME`` in the task spec has each message's ``header.frame_id``
compared with it; a mismatch is counted in ``mismatches`` (topic -> count, in the assembler's
``stats()`` and ``hints()``, the last frame seen in ``last``) and the message is used
(``frame_mismatch: warn``, the default) or skipped (``skip``: also counted as the skipped
reason ``frame_mismatch``).  The trigger's frame is kept in ``trigger_frame`` (the frame of
the estimator's outputs when the spec declares none).
"""
from __future__ import annotations

from collections import Counter
from typing import Any, Callable

from .readers import frame_of

__all__ = ['FrameChecks']


class FrameChecks:
    """The declared frames of a spec's inputs, what arrived in another frame, and the
    trigger's frame."""

    def __init__(self, spec, count: Callable[[str, str, str], None]):
        self.declared = dict(spec.frames)          # topic -> FrameCheck
        self.trigger = spec.trigger
        self._count = count
        self.mismatches: Counter = Counter()       # topic -> messages in another frame
        self.last: dict[str, str | None] = {}      # topic -> the last mismatching frame
        self.trigger_frame: str | None = None      # frame_id of the first trigger message
        self.trigger_known = spec.trigger is None   # nothing to learn without a trigger

    def accept(self, topic: str, msg: Any) -> bool:
        """False: the message is in another frame and the spec says to skip it."""
        if not self.trigger_known and topic == self.trigger:
            self.trigger_frame, self.trigger_known = frame_of(msg), True
        check = self.declared.get(topic)
        if check is None:
            return True
        frame = frame_of(msg)
        if frame == check.frame:
            return True
        self.mismatches[topic] += 1
        self.last[topic] = frame
        if check.mismatch == 'skip':
            self._count(topic, 'frame_mismatch', f'frame {frame!r}, expected {check.frame!r}')
            return False
        return True

    def hints(self) -> list[str]:
        hints = []
        for topic, n in self.mismatches.items():
            check = self.declared[topic]
            hints.append(f'{n} message(s) on {topic} in frame {self.last.get(topic)!r}, '
                         f'expected {check.frame!r} ('
                         + ('skipped' if check.mismatch == 'skip' else
                            'used anyway: set frame_mismatch: skip to refuse them') + ')')
        return hints
