"""The estimator's diagnostics: a status that follows the state of the last period.

Pure Python (no rclpy): :class:`DiagnosticsState` turns counter snapshots, one per
``diagnostics_period``, into (level, message, key/values).  The level says what happened in
the LAST period, so it clears when its cause does:

* ERROR  filter or internal errors in the last period (the count since start stays a value);
* WARN   no model step yet; no step for ``STALL_PERIODS`` periods after steps flowed; messages
         or steps skipped, steps missed (trigger-stamp gaps, ``Assembler.missed_steps``) or
         non-finite outputs withheld in the last period;
* OK     steps flowing, with their rate.
"""
from __future__ import annotations

import numpy as np

OK, WARN, ERROR = 0, 1, 2
STALL_PERIODS = 3          # periods without a step (after steps flowed) before WARN


def assembler_counts(asm) -> dict:
    """Counters of the assembler as diagnostics keys; ``missed_steps`` and the skip reason
    ``stamp_jump`` come from assemblers that detect them (0 / absent otherwise)."""
    kv = {}
    for reason, n in sorted(asm.skipped.items()):
        kv[f'skipped_{reason}'] = n
    for (topic, reason), n in sorted(asm.skipped_by_topic.items()):
        kv[f'skipped_{reason}:{topic}'] = n
    for reason, n in sorted(asm.dropped_steps.items()):
        kv[f'dropped_step_{reason}'] = n
    kv['skipped_total'] = sum(asm.skipped.values()) + sum(asm.dropped_steps.values())
    kv['missed_steps'] = int(getattr(asm, 'missed_steps', 0))
    return kv


class DiagnosticsState:
    """Per-period state of the estimator's status; ``update`` once per period."""

    def __init__(self, now: float):
        self.t_last = now
        self.t_progress = now          # last period end at which the step count had moved
        self.prev = {'steps': 0, 'errors': 0, 'skipped': 0, 'missed': 0, 'non_finite': 0}

    def update(self, now: float, period: float, steps: int, errors: int, skipped: int,
               missed: int, non_finite: int, last_error: str = '', hint: str = ''):
        """(level, message, step_rate_hz) of the period that ends at ``now`` (monotonic s);
        ``period``: the diagnostics period."""
        dt = max(1e-9, now - self.t_last)
        cur = {'steps': steps, 'errors': errors, 'skipped': skipped, 'missed': missed,
               'non_finite': non_finite}
        new = {k: cur[k] - self.prev[k] for k in cur}
        self.prev, self.t_last = cur, now
        rate = new['steps'] / dt
        if new['steps'] > 0 or steps == 0:
            self.t_progress = now
        idle = now - self.t_progress
        problems = []           # (level, text), most severe first after sorting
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
        if new['skipped']:
            problems.append((WARN, f'{new["skipped"]} messages/steps skipped in the last period'))
        if new['non_finite']:
            problems.append((WARN, f'{new["non_finite"]} non-finite outputs withheld in the '
                                   f'last period'))
        if not problems:
            return OK, f'{rate:.1f} steps/s', rate
        problems.sort(key=lambda p: -p[0])
        return problems[0][0], '; '.join(text for _, text in problems), rate


def latency_values(lat_us) -> dict:
    if not lat_us:
        return {}
    lat = np.asarray(lat_us)
    p50, p99 = np.percentile(lat, [50, 99])
    return {'latency_us_p50': f'{p50:.1f}', 'latency_us_p99': f'{p99:.1f}',
            'latency_us_max': f'{lat.max():.1f}'}
