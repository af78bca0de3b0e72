"""The diagnostics status of the star_ros nodes, without ROS: one builder for the estimator and
the controller.  The node only turns a :class:`Status` into ``diagnostic_msgs``
(``star_ros.nodes.diagnostics``).

:class:`DiagnosticsState` turns counter snapshots, one per ``diagnostics_period``, into
(level, message, rate).  The level says what happened in the LAST period, so it clears when its
cause does, except for *standing* problems (a clock mismatch, a second node of the same name),
which hold while their cause does:

* ERROR  filter or internal errors in the last period (the count since start stays a value);
         another node with this node's name;
* WARN   no model step yet; no step for ``STALL_PERIODS`` periods after steps flowed; messages
         or steps skipped, steps missed or lost (stamp gaps; the filter restarted from the
         prior within the episode), the stamps going back, or non-finite outputs withheld in
         the last period; stamps on another clock than the node's;
* OK     steps flowing, with their rate.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['ERROR', 'OK', 'STALL_PERIODS', 'WARN', 'DiagnosticsState', 'Status',
           'assembler_counts', 'latency_values', 'status_of']

OK, WARN, ERROR = 0, 1, 2
STALL_PERIODS = 3          # periods without a step (after steps flowed) before WARN


@dataclass
class Status:
    """One diagnostics status: what ``diagnostic_msgs/DiagnosticStatus`` carries."""

    level: int
    name: str
    message: str
    hardware_id: str = ''
    values: dict = field(default_factory=dict)     # key -> value (any; str() when sent)


def status_of(problems: list[tuple[int, str]], ok_message: str, name: str, hardware_id: str,
              values: dict) -> Status:
    """The Status of a node's problems ``(level, text)``: the worst level, the texts most
    severe first; ``ok_message`` if there are none."""
    if not problems:
        return Status(OK, name, ok_message, hardware_id, values)
    problems = sorted(problems, key=lambda p: -p[0])
    return Status(problems[0][0], name, '; '.join(t for _, t in problems), hardware_id, values)


def assembler_counts(asm) -> dict:
    """Counters of the assembler as diagnostics keys; counters an assembler lacks are 0 /
    absent."""
    kv = {}
    for reason, n in sorted(asm.skipped.items()):
        kv[f'skipped_{reason}'] = n
    for (topic, reason), n in sorted(asm.skipped_by_topic.items()):
        kv[f'skipped_{reason}:{topic}'] = n
    for reason, n in sorted(asm.dropped_steps.items()):
        kv[f'dropped_step_{reason}'] = n
    kv['skipped_total'] = sum(asm.skipped.values()) + sum(asm.dropped_steps.values())
    kv['missed_steps'] = int(getattr(asm, 'missed_steps', 0))
    for key in ('loss_gaps', 'jumps_back'):
        if hasattr(asm, key):
            kv[key] = int(getattr(asm, key))
    for topic, n in sorted(getattr(asm, 'received', {}).items()):
        kv[f'received:{topic}'] = n
    for key in ('lost_messages', 'sequence_gaps'):
        lost = getattr(asm, key, None)
        if lost is not None:
            kv[key] = sum(lost.values())
            for topic, n in sorted(lost.items()):
                kv[f'{key}:{topic}'] = n
    return kv


class DiagnosticsState:
    """Per-period state of a node's status; ``update`` once per period."""

    KEYS = ('steps', 'errors', 'skipped', 'missed', 'non_finite', 'restarts', 'jumps_back')

    def __init__(self, now: float):
        self.t_last = now
        self.t_progress = now          # last period end at which the step count had moved
        self.prev = dict.fromkeys(self.KEYS, 0)

    def update(self, now: float, period: float, steps: int, errors: int, skipped: int,
               missed: int, non_finite: int, last_error: str = '', hint: str = '', *,
               restarts: int = 0, jumps_back: int = 0, standing: list = ()):
        """(level, message, step_rate_hz) of the period that ends at ``now`` (monotonic s);
        ``period``: the diagnostics period; ``standing``: problems ``(level, text)`` that
        hold now whatever the period saw."""
        cur = dict(zip(self.KEYS, (steps, errors, skipped, missed, non_finite, restarts,
                                   jumps_back)))
        problems, rate = self._period_problems(now, period, cur, last_error, hint)
        flowing = f'{rate:.1f} steps/s'
        standing = sorted(standing, key=lambda p: -p[0])
        if not problems and standing and standing[0][0] < ERROR:
            # steps flow, but a warning stands: say both
            problems = [(standing[0][0], f'{flowing}; {standing[0][1]}'), *standing[1:]]
        else:
            problems += list(standing)
        st = status_of(problems, flowing, '', '', {})
        return st.level, st.message, rate

    def _period_problems(self, now, period, cur, last_error, hint):
        dt = max(1e-9, now - self.t_last)
        new = {k: cur[k] - self.prev[k] for k in cur}
        self.prev, self.t_last = cur, now
        steps = cur['steps']
        rate = new['steps'] / dt
        if new['steps'] > 0 or steps == 0:
            self.t_progress = now
        idle = now - self.t_progress
        problems = []
        if new['errors']:
            problems.append((ERROR, f'{new["errors"]} filter errors in the last period'
                             + (f': {last_error}' if last_error else '')))
        if steps == 0:
            problems.append((WARN, 'no model step yet' + (f' ({hint})' if hint else '')))
        elif idle >= STALL_PERIODS * period * 0.999:
            problems.append((WARN, f'no model step for {idle:.1f} s'
                             + (f' ({hint})' if hint else '')))
        if new['missed']:
            problems.append((WARN, f'{new["missed"]} steps missed in the last period '
                                   f'(gaps in the trigger stamps)'))
        if new['restarts']:
            problems.append((WARN, f'the filter restarted from the prior {new["restarts"]} '
                                   f'time(s) in the last period after lost steps (the '
                                   f'episode continues)'))
        if new['jumps_back']:
            problems.append((WARN, f'the stamps went back {new["jumps_back"]} time(s) in the '
                                   f'last period (a clock stepped back?)'))
        if new['skipped']:
            problems.append((WARN, f'{new["skipped"]} messages/steps skipped in the last period'))
        if new['non_finite']:
            problems.append((WARN, f'{new["non_finite"]} non-finite outputs withheld in the '
                                   f'last period'))
        return problems, rate


def latency_values(lat_us, key: str = 'latency_us', scale: float = 1.0) -> dict:
    """p50 / p99 / max of the latencies as diagnostics keys (``key``_p50 ...)."""
    if not lat_us:
        return {}
    lat = np.asarray(lat_us) * scale
    p50, p99 = np.percentile(lat, [50, 99])
    return {f'{key}_p50': f'{p50:.1f}', f'{key}_p99': f'{p99:.1f}', f'{key}_max': f'{lat.max():.1f}'}
