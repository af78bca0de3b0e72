"""``ros2 run star_ros controller``: phase-aware model-predictive control from live topics.

Subscribes to the task spec's state topics (relative names, sensor-data QoS) and assembles
the state ``s_k`` with the task spec's Assembler (stepping on the state topics, since the
action is what this node chooses), filters the phase with the model, plans with the
cross-entropy MPC of star_ros.control toward the goal (``goal``: geometry_msgs/PoseStamped
for the box target, std_msgs/Float64 for the mill angle offset, as the control spec says) and
publishes ``command`` (sensor_msgs/JointState stamped with the state's stamp: what the sim's
``controller:=external`` mode consumes), ``plan`` (star_ros_interfaces/PhasePlan) and
``diagnostics``.  Without a goal it commands the hold action.  Malformed input is counted and
skipped; no NaN is published; a missing or invalid model or control spec stops start-up with
one line (exit status 2).

    ros2 run star_ros controller --ros-args -p model_file:=push_star.npz -p goal:=[0.7]
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque

import numpy as np
from rclpy.node import Node

from .runtime import (Param, StartupError, declare_parameters, import_msg, input_qos, node_main,
                      one_line, output_qos)
from .estimator import load_for_estimation

NAME = 'controller'

PARAMS = (
    Param('model_file', 'string', '', 'Model file written by the trainer (.npz). Required.'),
    Param('task_spec', 'string', '',
          'Task spec YAML (a path, or push / mill); empty: the spec in the model metadata.'),
    Param('control_spec', 'string', '',
          'YAML file with a top-level control: section; empty: the task spec\'s control: '
          'section, else the one star_ros.control ships for the task.'),
    Param('goal', 'double_array', [],
          'Initial goal (the control spec\'s goal dimensions, e.g. [box_x] in m, or the mill '
          'angle offset in rad); empty: none until a message on the goal topic.'),
    Param('horizon', 'int', 0, 'Planning horizon; 0: the control spec\'s.', 'model steps'),
    Param('samples', 'int', 0, 'Action sequences per CEM iteration; 0: the control spec\'s.'),
    Param('iterations', 'int', 0, 'CEM iterations per step; 0: the control spec\'s.'),
    Param('rollout', 'string', 'mixture',
          'Phase rollout per sample: the phase mixture, or sampled phase paths.',
          choices=('mixture', 'sampled')),
    Param('particles', 'int', 4, 'Sampled phase paths per action sequence (rollout sampled).'),
    Param('seed', 'int', 0, 'Seed of the planner\'s sampling.'),
    Param('input_qos_depth', 'int', 100, 'Queue depth of the input subscriptions.', 'messages'),
    Param('input_reliability', 'string', 'best_effort',
          'Reliability of the state subscriptions.', choices=('best_effort', 'reliable')),
    Param('output_qos_depth', 'int', 50, 'Queue depth of the (reliable) outputs.', 'messages'),
    Param('max_pending_steps', 'int', 8,
          'Steps that may wait for late messages before being resolved.', 'steps'),
    Param('diagnostics_period', 'double', 1.0, 'Period of the diagnostics message.', 's'),
    Param('executor', 'string', 'events', 'rclpy executor.', choices=('events', 'single_threaded')),
)

SUMMARY = __doc__.split('\n\n')[1]
TOPICS = """topics (relative names):
  inputs    the task spec's state topics (e.g. hand_pose, desired_hand_pose, marker_pose)
  goal      geometry_msgs/PoseStamped (push) or std_msgs/Float64 (mill): the control spec's
  command   sensor_msgs/JointState      name = action names, position = the action
  plan      star_ros_interfaces/PhasePlan  planned actions, phases and states
  diagnostics  diagnostic_msgs/DiagnosticArray"""


def load_controller(p: dict):
    """(LoadedModel, ControlSpec, PhaseController) from the node's parameters; StartupError."""
    from star_ros.control import ControlSpecError, PhaseController, load_control_spec
    lm = load_for_estimation(p['model_file'], p['task_spec'])
    try:
        cs = load_control_spec(lm.spec, p['control_spec'] or None, phase_names=lm.phase_names)
    except ControlSpecError as exc:
        raise StartupError(one_line(exc)) from None
    opts = {k: p[k] for k in ('horizon', 'samples', 'iterations') if p[k]}
    try:
        ctl = PhaseController(lm.params, cs, rollout=p['rollout'], particles=p['particles'],
                              seed=p['seed'], **opts)
        if p['goal']:
            ctl.set_goal(p['goal'])
    except ValueError as exc:
        raise StartupError(f'parameter goal / control spec {cs.source}: {one_line(exc)}') from None
    return lm, cs, ctl


def goal_values(cs, msg) -> list:
    """The goal dimensions' values from a goal message (PoseStamped fields or Float64 data)."""
    out = []
    for fld in cs.goal_fields:
        if fld == 'data':
            out.append(float(msg.data))
        elif fld == 'yaw':
            q = msg.pose.orientation
            out.append(math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))
        else:
            out.append(float(getattr(msg.pose.position, fld.split('.')[1])))
    return out


class ControllerNode(Node):
    def __init__(self):
        super().__init__(NAME)
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from star_ros.control import state_assembler
        self.p = declare_parameters(self, PARAMS)
        self.activity = 0
        self.lm, self.cs, self.ctl = load_controller(self.p)
        self.PhasePlan = import_msg('star_ros_interfaces/msg/PhasePlan')
        oq = output_qos(self.p['output_qos_depth'])
        self.pub_cmd = self.create_publisher(JointState, 'command', oq)
        self.pub_plan = self.create_publisher(self.PhasePlan, 'plan', oq)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', oq)
        self.asm = state_assembler(self.lm.spec, max(1, self.p['max_pending_steps']))
        iq = input_qos(self.p['input_qos_depth'], self.p['input_reliability'])
        for topic, mt in self.asm.spec.topics.items():
            self.create_subscription(import_msg(mt), topic, self._callback(topic), iq)
        self.create_subscription(import_msg(self.cs.goal_type), self.cs.goal_topic, self._on_goal,
                                 input_qos(10, 'reliable'))
        self.m_cmd = JointState(name=list(self.lm.spec.action_names))
        self.counters = dict.fromkeys(('steps', 'planned', 'held_no_goal', 'episodes', 'goals',
                                       'bad_goals', 'filter_errors', 'non_finite_actions',
                                       'internal_errors'), 0)
        self.plan_ms = deque(maxlen=500)
        self.last = {}
        self._last_error = ''
        self._next_diag = time.monotonic() + float(self.p['diagnostics_period'])
        self.get_logger().info(
            f'model {self.lm.path} ({self.lm.params.kind}, K={self.lm.K}), task '
            f'{self.lm.spec.task}, control {self.cs.source}, horizon {self.ctl.mpc.H}, '
            f'{self.ctl.mpc.N} samples x {self.ctl.mpc.iterations} iterations')

    # -- input ------------------------------------------------------------------------
    def _on_goal(self, msg):
        self.activity += 1
        try:
            self.ctl.set_goal(goal_values(self.cs, msg))
            self.counters['goals'] += 1
        except (AttributeError, TypeError, ValueError) as exc:
            self.counters['bad_goals'] += 1
            self._last_error = f'goal: {one_line(exc)}'

    def _callback(self, topic):
        def cb(msg):
            self.activity += 1
            try:
                for step in self.asm.push(topic, 0, msg):
                    self._step(step)
            except Exception as exc:   # a bug must not take the node down: count, reset
                self.counters['internal_errors'] += 1
                self.ctl.reset()
                self._last_error = f'{type(exc).__name__}: {one_line(exc)}'
                if self.counters['internal_errors'] == 1:
                    self.get_logger().error(f'internal error on {topic}: {self._last_error}')
        return cb

    # -- per step ---------------------------------------------------------------------
    def _step(self, step):
        t0 = time.perf_counter()
        if step.new_episode:
            self.counters['episodes'] += 1
        try:
            dec = self.ctl.step(step.state, new_episode=step.new_episode)
        except ValueError as exc:
            self.counters['filter_errors'] += 1
            self._last_error = one_line(exc)
            self.ctl.reset()
            return
        action = dec.action
        if not np.all(np.isfinite(action)):
            self.counters['non_finite_actions'] += 1
            action = self.ctl.zero_action
        self.counters['steps'] += 1
        self.counters['planned' if dec.plan is not None else 'held_no_goal'] += 1
        self.m_cmd.header.stamp.sec, self.m_cmd.header.stamp.nanosec = divmod(step.stamp_ns, 10**9)
        self.m_cmd.position = [float(a) for a in action]
        self.pub_cmd.publish(self.m_cmd)
        self.plan_ms.append(1e3 * (time.perf_counter() - t0))
        if dec.plan is not None:
            self._publish_plan(step.stamp_ns, dec.plan)
            self.last = {'cost': dec.plan.cost, 'expected_violations': dec.plan.expected_violations,
                         'goal': ','.join(f'{g:.4g}' for g in dec.goal),
                         'phase_prior': ','.join(f'{x:.3f}' for x in dec.phase_prior)}

    def _publish_plan(self, stamp_ns, plan):
        if not (np.all(np.isfinite(plan.state_means)) and math.isfinite(plan.cost)):
            self.counters['non_finite_actions'] += 1
            return
        msg = self.PhasePlan()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        msg.header.frame_id = self.lm.spec.task
        msg.phase_names = list(self.lm.phase_names)
        msg.state_names = list(self.lm.spec.state_names)
        msg.action_names = list(self.lm.spec.action_names)
        msg.horizon = int(plan.actions.shape[0])
        msg.actions = plan.actions.ravel().tolist()
        msg.phase_probabilities = plan.phase_probabilities.ravel().tolist()
        msg.state_means = plan.state_means.ravel().tolist()
        msg.cost = float(plan.cost)
        msg.expected_violations = float(plan.expected_violations)
        self.pub_plan.publish(msg)

    # -- diagnostics ------------------------------------------------------------------
    def tick(self, now):
        if now >= self._next_diag:
            period = float(self.p['diagnostics_period'])
            self._next_diag = max(self._next_diag + period, now + 0.5 * period)
            self._diag()

    def _diag(self):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        c = self.counters
        kv = list(c.items())
        if self.plan_ms:
            ms = np.asarray(self.plan_ms)
            kv += [('step_ms_p50', f'{np.percentile(ms, 50):.2f}'),
                   ('step_ms_max', f'{ms.max():.2f}')]
        kv += list(self.last.items())
        for reason, n in sorted(self.asm.skipped.items()):
            kv.append((f'skipped_{reason}', n))
        for reason, n in sorted(self.asm.dropped_steps.items()):
            kv.append((f'dropped_step_{reason}', n))
        kv += list(self.lm.info.items()) + [('control_spec', self.cs.source)]
        if c['filter_errors'] or c['internal_errors']:
            level, text = DiagnosticStatus.ERROR, f'errors: {self._last_error}'
        elif self.ctl.goal_message is None:
            level, text = DiagnosticStatus.WARN, f'no goal yet (on {self.cs.goal_topic})'
        elif c['steps'] == 0:
            level, text = DiagnosticStatus.WARN, 'no state yet'
        else:
            level, text = DiagnosticStatus.OK, f'{c["planned"]} steps planned'
        st = DiagnosticStatus(level=level, name=f'{self.get_name()}: phase-aware MPC',
                              message=text, hardware_id=self.lm.info['model_file'],
                              values=[KeyValue(key=k, value=str(v)) for k, v in kv])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


def main(argv=None) -> int:
    return node_main(NAME, SUMMARY, PARAMS, TOPICS, ControllerNode, argv,
                     'Parameters of `ros2 run star_ros controller` (README.md).')


if __name__ == '__main__':
    sys.exit(main())
