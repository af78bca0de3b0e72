"""``ros2 run star_ros lifecycle_estimator``: the estimator as a managed (lifecycle) node.

Same parameters, topics and behaviour as ``estimator``, driven by the lifecycle services
(``~/change_state``, ``~/get_state``; ``ros2 lifecycle set /estimator configure``):

* configure   loads and checks the model file and the task spec (a model that does not load
              fails the transition: the reason is logged, the node stays unconfigured) and
              creates the publishers (phase, phase/change, predicted_state, /diagnostics) as
              lifecycle publishers, inactive;
* activate    activates them and creates the input subscriptions: steps flow;
* deactivate  destroys the subscriptions and deactivates the publishers: nothing is received
              or published while inactive, and the topics stay in the graph;
* cleanup     destroys the publishers and unloads the model;  shutdown  destroys whatever is
              open.

With launch: ``estimator.launch.py managed:=true [autostart:=true]`` starts it with
launch_ros' ``LifecycleNode`` (transition events in launch).

A separate executable rather than a parameter: the node's class (and so its services) must be
chosen before any parameter is read, and a launch file starts it with ``LifecycleNode``.
"""
from __future__ import annotations

import sys

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from ..runtime import StartupError, node_main
from .node import INTRO, NAME, PARAMS, TOPICS
from .core import EstimatorCore
from .startup import install_when_heard
from .model import load_for_estimation

SUMMARY = __doc__.split('\n\n')[1]


class LifecycleEstimatorNode(EstimatorCore, LifecycleNode):
    """The managed estimator; starts unconfigured (``EstimatorNode`` is the plain one)."""

    def __init__(self, node_name: str = NAME, **kwargs):
        from star_ros.entry_points import require_packages
        require_packages('numpy', 'scipy', 'numba')   # said at start, not at configure
        super().__init__(node_name, **kwargs)
        self._setup(PARAMS)

    def on_configure(self, state):
        try:
            self.lm = load_for_estimation(self.p['model_file'], self.p['task_spec'],
                                          self.p['phase_names'])
        except StartupError as exc:
            self.get_logger().error(f'configure failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        self._open_outputs()
        self.get_logger().info(f'configured: model {self.lm.path}, K={self.lm.K}')
        return super().on_configure(state)

    def on_activate(self, state):
        result = super().on_activate(state)          # the lifecycle publishers publish
        install_when_heard(self)
        self.get_logger().info(f'active: inputs {", ".join(self.lm.spec.topics)}')
        return result

    def on_deactivate(self, state):
        self._close_inputs()
        self.out = self._wait = None                 # no step, no diagnostics while inactive
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        self._close_outputs()
        self.lm = self.asm = self.fs = None
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        self._close_inputs()
        self._close_outputs()
        self.lm = self.asm = self.fs = None
        return super().on_shutdown(state)


def main(argv=None) -> int:
    return node_main('lifecycle_estimator', SUMMARY, PARAMS, TOPICS, LifecycleEstimatorNode,
                     argv, INTRO)


if __name__ == '__main__':
    sys.exit(main())
