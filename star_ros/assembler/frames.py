"""Frames and episode markers of the :class:`~star_ros.assembler.Assembler` (a mixin).  No rclpy.

Frames: a topic declared with ``frame: NAME`` in the task spec has each message's
``header.frame_id`` compared with it; a mismatch is counted in ``frame_mismatches`` (topic ->
count, in :meth:`stats` and :meth:`hints`, the last frame seen in ``last_frames``) and the
message is used (``frame_mismatch: warn``, the default) or skipped (``skip``: also counted as
the skipped reason ``frame_mismatch``).  The trigger's frame is kept in ``trigger_frame`` (the
frame of the estimator's outputs when the spec declares none).

Episode markers (``step.episode_marker``): a message on the marker topic ends the current
episode -- the steps still waiting are resolved with what has arrived and the last set-point
step is released, as at the end of a bag -- and the next step starts a new episode.
"""
from __future__ import annotations

from typing import Any

from .readers import frame_of

__all__ = ['FramesAndMarkers']


class FramesAndMarkers:
    """Frame checks and episode markers (mixin; state set up in ``Assembler.__init__``)."""

    def _frame_ok(self, topic: str, check, msg: Any) -> bool:
        """False: the message is in another frame and the spec says to skip it."""
        frame = frame_of(msg)
        if frame == check.frame:
            return True
        self.frame_mismatches[topic] += 1
        self.last_frames[topic] = frame
        if check.mismatch == 'skip':
            self._count(topic, 'frame_mismatch', f'frame {frame!r}, expected {check.frame!r}')
            return False
        return True

    def mark_episode_boundary(self) -> list:
        """End the current episode now (an episode-marker message): returns the steps it
        releases; the next step starts a new episode."""
        out = self.flush()
        self._last_step_stamp = None      # trigger mode: the next step opens an episode
        self._last_any = None             # period mode: the grid starts again
        self._break = True
        self.episode_markers += 1
        return out

    def frame_hints(self) -> list[str]:
        hints = []
        for topic, n in self.frame_mismatches.items():
            check = self.spec.frames[topic]
            hints.append(f'{n} message(s) on {topic} in frame {self.last_frames.get(topic)!r}, '
                         f'expected {check.frame!r} ('
                         + ('skipped' if check.mismatch == 'skip' else
                            'used anyway: set frame_mismatch: skip to refuse them') + ')')
        return hints
