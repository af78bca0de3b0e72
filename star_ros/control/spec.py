"""The controller's part of a task spec: the optional ``control:`` section.

A task spec carries ``control:`` (read here from the spec's raw dict, so the task spec
loader need not know it; the shipped ``config/push.yaml`` and ``config/mill.yaml`` have one);
a spec without one (e.g. the copy inside a model file trained before it had one) takes the
section of the shipped spec of the same task name.  A standalone YAML file with a top-level
``control:`` key works too.  Format::

    control:
      goal:                          # what the goal topic sets
        topic: goal                  # relative name
        type: geometry_msgs/msg/PoseStamped     # or std_msgs/msg/Float64
        dims: {box_x: position.x}    # goal state dimension <- message field (data for Float64)
        relative: false              # true: goal = value at the episode's first step + message
        tolerance: {box_x: 0.01}     # success: |s - goal| <= tolerance on every goal dimension
      weights: {box_x: 1.0}          # cost of (error / tolerance)^2 per goal dimension and step
      terminal_weight: 5.0           # extra weight of the last planned state
      action_bounds: {push_dx: [-0.01, 0.01], push_dy: [0.0, 0.0]}
      action_weight: 0.01            # cost of (action / half-range)^2 per step
      nominal_action: {push_dx: 0.01}   # the planner's first mean (default: mid-range)
      phase_goal: {phase: firm_grasp, weight: 1.0}   # optional: cost of 1 - p(phase) per step
      constraints:                   # per-phase constraints, soft in the planner, counted
        - name: stiction_force_limit
          in_phases: [stiction]      # or unless_phases: [...]
          diff: [desired_x, hand_x]  # the quantity: diff of two states, `state:` or `action:`
          max: 0.09                  # and/or min:, max_abs:
          weight: 100.0
      horizon: 10                    # planner defaults (the controller node's parameters
      samples: 256                   #   override them)
      iterations: 4

Errors raise :class:`ControlSpecError` naming the source and the key.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np


from star_ros.taskspec.validators import (check_integer, check_known_keys, check_name, check_number,
                                          check_relative, spec_error)

__all__ = ['Constraint', 'ControlSpec', 'ControlSpecError',
           'load_control_spec', 'GOAL_FIELDS']

POSE = 'geometry_msgs/msg/PoseStamped'
FLOAT64 = 'std_msgs/msg/Float64'
GOAL_FIELDS = {POSE: ('position.x', 'position.y', 'position.z', 'yaw'), FLOAT64: ('data',)}

class ControlSpecError(ValueError):
    """A bad ``control:`` section; the message names the source and the key."""


@dataclass(frozen=True)
class Constraint:
    name: str
    phases: tuple            # phase indices where the constraint applies
    kind: str                # 'diff' | 'state' | 'action'
    index: tuple             # (i, j) for diff, (i,) otherwise
    lo: float                # -inf when unbounded
    hi: float                # +inf when unbounded
    weight: float
    scale: float             # normalization of the violation (its bound's magnitude, or 1)

    def quantity(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The constrained quantity at every (..., step): states (..., H, n), actions (..., H, m)
        (the state in which the transition starts and its action)."""
        if self.kind == 'diff':
            return states[..., self.index[0]] - states[..., self.index[1]]
        if self.kind == 'state':
            return states[..., self.index[0]]
        return actions[..., self.index[0]]

    def violation(self, states, actions) -> np.ndarray:
        q = self.quantity(states, actions)
        return np.maximum(q - self.hi, 0.0) + np.maximum(self.lo - q, 0.0)


@dataclass(frozen=True)
class ControlSpec:
    task: str
    goal_topic: str
    goal_type: str
    goal_dims: tuple          # state indices
    goal_fields: tuple        # message fields, same order
    relative: bool
    tolerance: np.ndarray     # (len(goal_dims),)
    weights: np.ndarray       # (len(goal_dims),)
    terminal_weight: float
    action_lo: np.ndarray     # (m,)
    action_hi: np.ndarray
    action_weight: float
    nominal_action: np.ndarray   # (m,) the planner's initial mean
    constraints: tuple
    phase_goal: int | None
    phase_goal_weight: float
    planner: dict = field(default_factory=dict)
    source: str = ''

    def goal_names(self, state_names) -> list[str]:
        return [state_names[i] for i in self.goal_dims]

    def reached(self, state, goal) -> bool:
        err = np.abs(np.asarray(state)[list(self.goal_dims)] - np.asarray(goal))
        return bool(np.all(err <= self.tolerance))


# the task spec's validators, with ControlSpecError and the keys under control.
def _err(src, key, msg):
    return spec_error(src, f'control.{key}', msg, ControlSpecError)


def _mapping(src, key, v) -> Mapping:
    """An optional mapping section (absent or null: empty)."""
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise _err(src, key, f'must be a mapping, not {type(v).__name__}')
    return v


def _num(src, key, v, *, positive=False):
    """A weight, tolerance or bound magnitude: finite and >= 0 (> 0 if ``positive``)."""
    return check_number(src, f'control.{key}', v, positive=positive, nonneg=True,
                        error=ControlSpecError)


def _signed(src, key, v):
    return check_number(src, f'control.{key}', v, error=ControlSpecError)


def _index(src, key, name, names, what):
    return check_name(src, f'control.{key}', name, names, what, error=ControlSpecError)


def _shipped_section(task: str, src: str) -> tuple[dict, str]:
    """The control: section of the shipped task spec named ``task``, and its source."""
    from star_ros.taskspec import TaskSpecError, load_task_spec
    try:
        shipped = load_task_spec(task)
    except TaskSpecError:
        shipped = None
    if shipped is None or shipped.raw.get('control') is None:
        raise ControlSpecError(f'{src}: no control: section, and no shipped task spec named '
                               f'{task!r} has one (give control_spec)')
    return shipped.raw['control'], shipped.source or task


def load_control_spec(task_spec, control=None, *, phase_names=None) -> ControlSpec:
    """The ControlSpec of a loaded TaskSpec.

    ``control``: a dict (the section), a YAML path whose top level has ``control:``, or None:
    then the task spec's raw ``control:`` section, else the one of the shipped spec of the
    same task name.
    ``phase_names``: the model's phase names (default: the task spec's model.phase_names).
    """
    src = task_spec.source or task_spec.task
    if control is None:
        section = task_spec.raw.get('control')
        if section is None:
            section, src = _shipped_section(task_spec.task, src)
    elif isinstance(control, (str, Path)):
        from star_ros.taskspec.safe_yaml import YamlLimitError, load_yaml_file
        path = Path(control)
        try:
            doc = load_yaml_file(path)
        except YamlLimitError as exc:
            raise ControlSpecError(str(exc)) from None
        if not isinstance(doc, dict) or 'control' not in doc:
            raise ControlSpecError(f'{path}: no top-level control: section')
        section, src = doc['control'], str(path)
    else:
        section = control
    if not isinstance(section, Mapping):
        raise ControlSpecError(f'{src}: control: must be a mapping')
    return _parse(copy.deepcopy(dict(section)), src, task_spec,
                  list(phase_names or task_spec.phase_names or []))


KNOWN = ('goal', 'weights', 'terminal_weight', 'action_bounds', 'action_weight', 'constraints',
         'phase_goal', 'nominal_action', 'horizon', 'samples', 'iterations')


def _parse(d, src, ts, phases) -> ControlSpec:
    check_known_keys(src, 'control.', d, KNOWN, error=ControlSpecError)
    states, actions = ts.state_names, ts.action_names
    goal = _goal(src, d, states)
    lo, hi = _action_bounds(src, _mapping(src, 'action_bounds', d.get('action_bounds')), actions)
    nominal = _nominal_action(src, _mapping(src, 'nominal_action', d.get('nominal_action')),
                              lo, hi, actions)
    listed = d.get('constraints') or []
    if not isinstance(listed, list):
        raise _err(src, 'constraints', f'must be a list, not {type(listed).__name__}')
    constraints = tuple(_constraint(src, i, c, states, actions, phases)
                        for i, c in enumerate(listed))
    pg, pgw = _phase_goal(src, d.get('phase_goal'), phases)
    planner = _planner_defaults(src, d)
    return ControlSpec(task=ts.task, **goal,
                       terminal_weight=_num(src, 'terminal_weight', d.get('terminal_weight', 0.0)),
                       action_lo=lo, action_hi=hi,
                       action_weight=_num(src, 'action_weight', d.get('action_weight', 0.0)),
                       nominal_action=nominal,
                       constraints=constraints, phase_goal=pg, phase_goal_weight=pgw,
                       planner=planner, source=src)


def _goal(src, d, states) -> dict:
    """The goal topic, its type and dimensions, the tolerance and the weights (which are per
    goal dimension), as ControlSpec fields."""
    goal = d.get('goal')
    if not isinstance(goal, Mapping):
        raise _err(src, 'goal', 'missing or not a mapping')
    gtype = goal.get('type', POSE)
    if not isinstance(gtype, str) or gtype not in GOAL_FIELDS:
        raise _err(src, 'goal.type', f'{gtype!r} is not one of {", ".join(GOAL_FIELDS)}')
    topic = check_relative(src, 'control.goal.topic', goal.get('topic', 'goal'),
                           error=ControlSpecError)
    dims = goal.get('dims')
    if not isinstance(dims, Mapping) or not dims:
        raise _err(src, 'goal.dims', 'must map goal state names to message fields')
    gidx, gfields = [], []
    for name, fld in dims.items():
        gidx.append(_index(src, f'goal.dims.{name}', name, states, 'state'))
        if not isinstance(fld, str) or fld not in GOAL_FIELDS[gtype]:
            raise _err(src, f'goal.dims.{name}', f'{fld!r} is not one of '
                                                 f'{", ".join(GOAL_FIELDS[gtype])} of {gtype}')
        gfields.append(fld)
    gnames = list(dims)
    tol = _mapping(src, 'goal.tolerance', goal.get('tolerance'))
    tolerance = np.array([_num(src, f'goal.tolerance.{n}', tol.get(n, 0.01), positive=True)
                          for n in gnames])
    w = _mapping(src, 'weights', d.get('weights'))
    for what, given in (('weights', w), ('goal.tolerance', tol)):
        stray = [k for k in given if k not in gnames]
        if stray:
            raise _err(src, f'{what}.{stray[0]}', f'not a goal dimension ({", ".join(gnames)})')
    weights = np.array([_num(src, f'weights.{n}', w.get(n, 1.0)) for n in gnames])
    return dict(goal_topic=topic, goal_type=gtype, goal_dims=tuple(gidx),
                goal_fields=tuple(gfields), relative=bool(goal.get('relative', False)),
                tolerance=tolerance, weights=weights)


def _action_bounds(src, bounds, actions) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) per action; every action must have both."""
    lo, hi = np.full(len(actions), -np.inf), np.full(len(actions), np.inf)
    for name, b in bounds.items():
        i = _index(src, f'action_bounds.{name}', name, actions, 'action')
        if not isinstance(b, (list, tuple)) or len(b) != 2:
            raise _err(src, f'action_bounds.{name}', f'must be [low, high], not {b!r}')
        lo[i], hi[i] = (_signed(src, f'action_bounds.{name}', v) for v in b)
        if lo[i] > hi[i]:
            raise _err(src, f'action_bounds.{name}', f'low {lo[i]} > high {hi[i]}')
    missing = [actions[i] for i in range(len(actions)) if np.isinf(lo[i]) or np.isinf(hi[i])]
    if missing:
        raise _err(src, 'action_bounds', f'every action needs bounds; missing {", ".join(missing)}')
    return lo, hi


def _nominal_action(src, given, lo, hi, actions) -> np.ndarray:
    """The planner's first mean: mid-range unless given, and inside the bounds."""
    nominal = 0.5 * (lo + hi)
    for name, v in given.items():
        i = _index(src, f'nominal_action.{name}', name, actions, 'action')
        nominal[i] = _signed(src, f'nominal_action.{name}', v)
        if not lo[i] <= nominal[i] <= hi[i]:
            raise _err(src, f'nominal_action.{name}', f'{v} is outside the bounds [{lo[i]}, {hi[i]}]')
    return nominal


def _phase_goal(src, g, phases) -> tuple[int | None, float]:
    """(phase index, weight) of the optional phase_goal:, (None, 0.0) without one."""
    if g is None:
        return None, 0.0
    if not isinstance(g, Mapping) or 'phase' not in g:
        raise _err(src, 'phase_goal', 'must be {phase: NAME, weight: W}')
    return (_index(src, 'phase_goal.phase', g['phase'], phases, 'phase'),
            _num(src, 'phase_goal.weight', g.get('weight', 1.0)))


def _planner_defaults(src, d) -> dict:
    """The given ones of horizon/samples/iterations (the controller node's parameters
    override them)."""
    planner = {}
    for key in ('horizon', 'samples', 'iterations'):
        if key in d:
            planner[key] = check_integer(src, f'control.{key}', d[key], error=ControlSpecError)
    return planner


def _constraint(src, i, c, states, actions, phases) -> Constraint:
    key = f'constraints[{i}]'
    if not isinstance(c, Mapping):
        raise _err(src, key, 'must be a mapping')
    allowed = ('name', 'in_phases', 'unless_phases', 'diff', 'state', 'action', 'min', 'max',
               'max_abs', 'weight')
    check_known_keys(src, f'control.{key}.', c, allowed, error=ControlSpecError)
    name = c.get('name') or f'constraint_{i}'
    if ('in_phases' in c) == ('unless_phases' in c):
        raise _err(src, key, 'set exactly one of in_phases: or unless_phases:')
    listed = c.get('in_phases', c.get('unless_phases'))
    if not isinstance(listed, list) or not listed:
        raise _err(src, f'{key}.in_phases', 'must be a non-empty list of phase names')
    idx = {_index(src, f'{key}.phases', p, phases, 'phase') for p in listed}
    if 'unless_phases' in c:
        idx = set(range(len(phases))) - idx
    kinds = [k for k in ('diff', 'state', 'action') if k in c]
    if len(kinds) != 1:
        raise _err(src, key, 'set exactly one of diff: [a, b], state: NAME, action: NAME')
    kind = kinds[0]
    if kind == 'diff':
        pair = c['diff']
        if not isinstance(pair, list) or len(pair) != 2:
            raise _err(src, f'{key}.diff', f'must be [state_a, state_b], not {pair!r}')
        index = tuple(_index(src, f'{key}.diff', s, states, 'state') for s in pair)
    elif kind == 'state':
        index = (_index(src, f'{key}.state', c['state'], states, 'state'),)
    else:
        index = (_index(src, f'{key}.action', c['action'], actions, 'action'),)
    lo, hi = -np.inf, np.inf
    if 'max_abs' in c:
        hi = _num(src, f'{key}.max_abs', c['max_abs'])
        lo = -hi
    if 'max' in c:
        hi = min(hi, _signed(src, f'{key}.max', c['max']))
    if 'min' in c:
        lo = max(lo, _signed(src, f'{key}.min', c['min']))
    if not (np.isfinite(lo) or np.isfinite(hi)):
        raise _err(src, key, 'needs a bound: min:, max: or max_abs:')
    bound = max(abs(b) for b in (lo, hi) if np.isfinite(b))
    return Constraint(str(name), tuple(sorted(idx)), kind, index, lo, hi,
                      _num(src, f'{key}.weight', c.get('weight', 100.0)), bound if bound > 0 else 1.0)
