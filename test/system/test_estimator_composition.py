"""EstimatorNode is a module-level class: two of them (one subclassed) in one process on one
executor, each under its own namespace, each estimating from its own inputs only."""
import time

import numpy as np
import pytest

from ros_helpers import Factory, tiny_episode, tiny_stream

pytestmark = [pytest.mark.dds, pytest.mark.filterwarnings('ignore::DeprecationWarning')]


def test_two_estimators_in_one_process(tiny_model):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from star_ros_interfaces.msg import PhaseEstimate
    from star_ros.model import load_model
    from star_ros.nodes.estimator import EstimatorNode

    class CountingEstimator(EstimatorNode):          # subclassable: extend the per-step hook
        def _step(self, step, t0):
            self.seen = getattr(self, 'seen', 0) + 1
            super()._step(step, t0)

    rng = np.random.default_rng(11)
    episodes = {'left': [tiny_episode(rng, T=30)], 'right': [tiny_episode(rng, T=25)]}
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        overrides = [Parameter('model_file', value=str(tiny_model)),
                     Parameter('input_reliability', value='reliable')]
        nodes = {'left': EstimatorNode(namespace='left', parameter_overrides=overrides,
                                       context=context),
                 'right': CountingEstimator('arm_estimator', namespace='right',
                                            parameter_overrides=overrides, context=context)}
        feeder = rclpy.create_node('feeder', context=context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        got = {arm: [] for arm in nodes}
        pubs, phase_subs = {}, {}
        for arm in nodes:
            pubs[arm] = {'hand_pose': feeder.create_publisher(PoseStamped, f'/{arm}/hand_pose', qos),
                         'command': feeder.create_publisher(JointState, f'/{arm}/command', qos)}
            phase_subs[arm] = feeder.create_subscription(
                PhaseEstimate, f'/{arm}/phase', lambda m, arm=arm: got[arm].append(m), qos)
        ex = SingleThreadedExecutor(context=context)
        for n in (*nodes.values(), feeder):
            ex.add_node(n)

        def spin(seconds, until=lambda: False):
            end = time.monotonic() + seconds
            while time.monotonic() < end and not until():
                ex.spin_once(timeout_sec=0.01)
        spin(10, lambda: all(p.get_subscription_count() == 1 for arm in pubs
                             for p in pubs[arm].values())
             and all(phase_subs[a].get_publisher_count() == 1 for a in nodes))
        f = Factory('rclpy')
        streams = {arm: list(tiny_stream(episodes[arm], f, labels=False)) for arm in nodes}
        for arm, stream in streams.items():
            for topic, _, msg in stream:
                pubs[arm][topic].publish(msg)
                spin(0.002)
        n_steps = {arm: len(episodes[arm][0][0]) for arm in nodes}
        spin(10, lambda: all(len(got[a]) >= n_steps[a] for a in nodes))
        assert nodes['left'].get_fully_qualified_name() == '/left/estimator'
        assert nodes['right'].get_fully_qualified_name() == '/right/arm_estimator'
        model = load_model(tiny_model)
        for arm in nodes:
            assert len(got[arm]) == n_steps[arm], (arm, len(got[arm]))
            s, a, _ = episodes[arm][0]
            ref = np.asarray(model.filter((s, a)))
            np.testing.assert_allclose([list(m.posterior) for m in got[arm][1:]], ref,
                                       rtol=1e-9, atol=1e-12)
        assert nodes['right'].seen == n_steps['right']
        assert nodes['left'].steps == n_steps['left']
        for n in (*nodes.values(), feeder):
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
