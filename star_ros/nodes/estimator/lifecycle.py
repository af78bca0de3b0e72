"""``ros2 run star_ros lifecycle_estimator``: the estimator as a managed (lifecycle) node.

Same parameters, topics and behaviour as ``estimator``, driven by the lifecycle services
(``~/change_state``, ``~/get_state``; ``ros2 lifecycle set /estimator configure``):

* configure   loads and checks the model file and the task spec; a model that does not load
              fails the transition (the reason is logged; the node stays unconfigured);
* activate    creates the publishers (phase, phase/change, predicted_state, /diagnostics) and
              the input subscriptions: steps flow;
* deactivate  destroys them (nothing is received or published while inactive);
* cleanup     unloads the model;  shutdown  destroys whatever is open.

A separate executable rather than a parameter: the node's class (and so its services) must be
chosen before any parameter is read, and a launch file starts it with ``LifecycleNode``.
"""
from __future__ import annotations

import sys

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from ..runtime import StartupError, node_main
from .node import INTRO, NAME, PARAMS, TOPICS
from .core import EstimatorCore
from .model import load_for_estimation

SUMMARY = __doc__.split('\n\n')[1]


class LifecycleEstimatorNode(EstimatorCore, LifecycleNode):
    """The managed estimator; starts unconfigured (``EstimatorNode`` is the plain one)."""

    def __init__(self, node_name: str = NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._setup(PARAMS)

    def on_configure(self, state):
        try:
            self.lm = load_for_estimation(self.p['model_file'], self.p['task_spec'],
                                          self.p['phase_names'])
        except StartupError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(f'configured: model {self.lm.path}, K={self.lm.K}')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        self._open_outputs()
        self._install(self.lm)
        self.get_logger().info(f'active: inputs {", ".join(self.lm.spec.topics)}')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        self._close_inputs()
        self._close_outputs()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        self.lm = self.asm = self.fs = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        self._close_inputs()
        self._close_outputs()
        self.lm = self.asm = self.fs = None
        return TransitionCallbackReturn.SUCCESS


def main(argv=None) -> int:
    return node_main('lifecycle_estimator', SUMMARY, PARAMS, TOPICS, LifecycleEstimatorNode,
                     argv, INTRO)


if __name__ == '__main__':
    sys.exit(main())
