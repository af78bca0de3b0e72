"""The contents of the estimator's and the controller's diagnostics statuses, without ROS: the
nodes gather their counters and the graph's answers, these functions make the
:class:`~.status.Status` (level, message, key/values), and ``star_ros.nodes.diagnostics``
converts it."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .clocks import clock_problem
from .status import (ERROR, OK, WARN, DiagnosticsState, Status, assembler_counts,
                     latency_values)

__all__ = ['NodeView', 'controller_status', 'estimator_status']


@dataclass
class NodeView:
    """What a node knows of itself and its surroundings at a diagnostics period."""

    name: str                        # the status name
    hardware_id: str = ''
    clock_ns: int = 0                # the node clock now (sim time under use_sim_time)
    use_sim_time: bool = False
    duplicate: str = ''              # another node of this name, in words
    last_error: str = ''
    counters: dict = field(default_factory=dict)   # the node's own counters
    info: dict = field(default_factory=dict)       # the model's description


def estimator_status(est, asm, dstate: DiagnosticsState, now: float, period: float,
                     view: NodeView, lat_us=()) -> Status:
    """The estimator's status: ``est`` a :class:`~.phase_estimator.PhaseEstimator`, ``asm``
    its Assembler, ``now`` monotonic seconds."""
    counts = assembler_counts(asm)
    hints = asm.hints()
    c = {**est.counters, **view.counters}
    clock = clock_problem(est.last_stamp, view.clock_ns, view.use_sim_time)
    standing = [(WARN, clock)] if clock else []
    if view.duplicate:
        standing.append((ERROR, view.duplicate))
    errors = c['filter_errors'] + c.get('internal_errors', 0)
    level, message, rate = dstate.update(
        now, period, est.steps, errors, counts['skipped_total'], counts['missed_steps'],
        c['non_finite_outputs'], view.last_error or est.last_error, hints[0] if hints else '',
        restarts=c['restarts_after_loss'],
        jumps_back=counts.get('jumps_back', 0) + c.get('node_clock_jumps_back', 0),
        standing=standing)
    kv = {'steps': est.steps, 'step_rate_hz': f'{rate:.2f}', **latency_values(lat_us)}
    if est.last_stamp and view.clock_ns:
        kv['stamp_age_ms_last'] = f'{(view.clock_ns - est.last_stamp) / 1e6:.2f}'
    if clock:
        kv['clock'] = clock
    lls = est.log_likelihoods
    kv['log_likelihood_last'] = f'{lls[-1]:.6g}' if lls else 'nan'
    kv['log_likelihood_mean'] = f'{np.mean(lls):.6g}' if lls else 'nan'
    kv['after_loss'] = 'the filter restarts from the prior; the episode and its step count go on'
    kv.update(counts)
    kv.update(c)
    kv['last_error'] = view.last_error or est.last_error
    kv.update(view.info)
    if view.duplicate:
        kv['duplicate_name'] = view.duplicate
    if hints:
        kv['hints'] = '; '.join(hints)
    return Status(level, view.name, message, view.hardware_id, kv)


def controller_status(counters: dict, asm, view: NodeView, *, goal_set: bool, goal_topic: str,
                      step_ms=(), last_plan: dict | None = None) -> Status:
    """The controller's status: errors, no goal yet, no state yet, else steps planned."""
    c = counters
    kv = dict(c)
    kv.update(latency_values(step_ms, key='step_ms'))
    kv.update(last_plan or {})
    for reason, n in sorted(asm.skipped.items()):
        kv[f'skipped_{reason}'] = n
    for reason, n in sorted(asm.dropped_steps.items()):
        kv[f'dropped_step_{reason}'] = n
    kv.update(view.info)
    problems = []
    if c['filter_errors'] or c['internal_errors']:
        problems.append((ERROR, f'errors: {view.last_error}'))
    if view.duplicate:
        problems.append((ERROR, view.duplicate))
    if not goal_set:
        problems.append((WARN, f'no goal yet (on {goal_topic})'))
    elif c['steps'] == 0:
        problems.append((WARN, 'no state yet'))
    if not problems:
        return Status(OK, view.name, f'{c["planned"]} steps planned', view.hardware_id, kv)
    problems.sort(key=lambda p: -p[0])
    return Status(problems[0][0], view.name, problems[0][1], view.hardware_id, kv)
