"""Phase-aware model-predictive control with a fitted STAR/ARHMM model (no ROS imports).

``spec`` (the task spec's ``control:`` section), ``rollout`` (vectorized model rollouts),
``mpc`` (the cross-entropy planner), ``controller`` (filter + planner per model step) and
``closed_loop`` (episodes against the headless simulator).
"""
from .controller import Decision, PhaseController, state_assembler, state_only_spec
from .mpc import PhaseMPC, Plan
from .rollout import ModelRollout, rollout_naive
from .spec import ControlSpec, ControlSpecError, load_control_spec

__all__ = ['ControlSpec', 'ControlSpecError', 'Decision', 'ModelRollout', 'PhaseController',
           'PhaseMPC', 'Plan', 'load_control_spec', 'rollout_naive', 'state_assembler',
           'state_only_spec']
