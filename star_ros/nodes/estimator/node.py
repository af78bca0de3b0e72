"""``ros2 run star_ros estimator``: online STAR phase estimation from live topics.

Subscribes to the task spec's input topics (relative names, sensor-data QoS), assembles model
steps with the same code as the trainer (star_ros.assembler), runs one ``filter_step`` per step
and publishes, per step, ``phase`` (star_ros/msg/PhaseEstimate, stamped with the step),
``predicted_state`` (StatePrediction, while someone subscribes) and, when the most likely phase
changes, ``phase/change`` (PhaseChange); ``/diagnostics`` once per ``diagnostics_period``.
Stamps come from the message headers (sim time under ``use_sim_time``), never from the wall
clock.  Malformed input is counted and skipped; a missing or invalid model file stops start-up
with a one-line reason (exit status 2).  Setting ``model_file``, ``task_spec`` or
``phase_names`` at runtime reloads the model.  ``~/reset`` (std_srvs/Trigger) starts a new
episode.  The managed (lifecycle) variant is ``ros2 run star_ros lifecycle_estimator``.

    ros2 run star_ros estimator --ros-args -p model_file:=push.npz
    ros2 run star_ros estimator --ros-args --params-file config/estimator.yaml -p use_sim_time:=true
    ros2 launch star_ros estimator.launch.py model_file:=push.npz namespace:=left
"""
from __future__ import annotations

import sys

from rclpy.node import Node

from ..runtime import Param, node_main
from .core import EstimatorCore
from .startup import install_when_heard
from .model import LoadedModel, load_for_estimation

__all__ = ['EstimatorNode', 'INTRO', 'NAME', 'PARAMS', 'SUMMARY', 'TOPICS', 'main']

NAME = 'estimator'

PARAMS = (
    Param('model_file', 'string', '',
          'Model file written by the trainer (.npz). Required. Setting it at runtime reloads '
          'the model (the old one stays if the new one cannot be loaded).', read_only=False),
    Param('task_spec', 'string', '',
          'Task spec YAML (a path, or a shipped spec by name: push, mill); empty: the spec '
          'stored in the model file metadata (task_spec) by the trainer. Setting it at '
          'runtime reloads.', read_only=False),
    Param('phase_names', 'string_array', [],
          'Names of the K phases (PhaseEstimate.phase_names, phase/change); empty: from the '
          'model metadata or the task spec model.phase_names, else phase_0..phase_K-1. A list '
          'of another length than K is refused, at start-up and when set.', read_only=False),
    Param('hardware_id', 'string', '',
          'diagnostic_msgs hardware_id of the status: the robot or arm whose inputs this '
          'estimator reads (e.g. left_arm); empty: none.'),
    Param('input_qos_depth', 'int', 100, 'Queue depth of the input subscriptions.', 'messages'),
    Param('input_reliability', 'string', 'best_effort',
          'Reliability of the input subscriptions (sensor-data QoS is best effort; reliable '
          'needs reliable publishers).', choices=('best_effort', 'reliable')),
    Param('output_qos_depth', 'int', 100,
          'Queue depth of the (reliable) outputs: steps a slow subscriber may lag behind '
          'before it loses any.', 'messages'),
    Param('publish_covariance', 'bool', True,
          'Fill StatePrediction.covariance (n x n, row-major); false leaves it empty.'),
    Param('diagnostics_period', 'double', 1.0, 'Period of the /diagnostics status (> 0).', 's',
          positive=True),
    Param('max_pending_steps', 'int', 8,
          'Steps that may wait for late messages of other topics before they are resolved '
          'with what has arrived.', 'steps'),
    Param('wait_for_subscribers', 'int', 0,
          'Before subscribing to the inputs, wait until phase has at least this many matched '
          'subscriptions (at most wait_timeout s), so that a recorder or controller started '
          'with the estimator gets its first estimate; 0: subscribe at once.', 'subscriptions'),
    Param('wait_timeout', 'double', 30.0,
          'Longest wait for wait_for_subscribers; then the inputs are subscribed anyway, with '
          'a warning.', 's', positive=True),
    Param('executor', 'string', 'events',
          'rclpy executor: events (EventsExecutor driven by spin_once, cheapest) or '
          'single_threaded.', choices=('events', 'single_threaded')),
)

SUMMARY = __doc__.split('\n\n')[1]
TOPICS = """topics (relative names, except /diagnostics):
  inputs          the task spec's topics (e.g. hand_pose, desired_hand_pose, marker_pose, command)
  phase           star_ros/msg/PhaseEstimate    every step: posterior, prior, most likely,
                                                       switch probability, log-likelihood
  phase/change    star_ros/msg/PhaseChange      the most likely phase changed
  predicted_state star_ros/msg/StatePrediction  E[s_k+1] (+ covariance), while subscribed
  /diagnostics    diagnostic_msgs/DiagnosticArray      status '<node>: phase estimation'
services: ~/reset (std_srvs/Trigger)"""
INTRO = 'Parameters of `ros2 run star_ros estimator` (docs/ros.md).'


class EstimatorNode(EstimatorCore, Node):
    """The estimator as a plain rclpy node: the model is loaded and the topics are opened in
    the constructor (StartupError with a one-line reason if the model does not load).

    ``EstimatorNode('left_estimator', namespace='left',
    parameter_overrides=[Parameter('model_file', value='left.npz')])`` builds one in a
    process of your own; several share an executor like any rclpy nodes."""

    def __init__(self, node_name: str = NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._setup(PARAMS)
        lm = load_for_estimation(self.p['model_file'], self.p['task_spec'],
                                 self.p['phase_names'])
        self._open_outputs()
        self.lm = lm
        install_when_heard(self)
        self.get_logger().info(
            f'model {lm.path}: K={lm.K} ({", ".join(lm.phase_names)}), task {lm.spec.task}; '
            f'inputs {", ".join(lm.spec.topics)}')


def main(argv=None) -> int:
    return node_main(NAME, SUMMARY, PARAMS, TOPICS, EstimatorNode, argv, INTRO)


if __name__ == '__main__':
    sys.exit(main())
