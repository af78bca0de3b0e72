"""The estimator's outputs written into pre-serialized CDR (no DDS): rclpy's own messages back,
and the bytes a strict independent reader (rosbags) accepts."""
import numpy as np
import pytest

from ros_helpers import REPO


@pytest.mark.filterwarnings('ignore::DeprecationWarning')   # lark, imported by rclpy
def test_packed_outputs_are_what_rclpy_serializes(tiny_model):
    """The per-step writes into pre-serialized CDR give rclpy's own messages back."""
    from rclpy.serialization import deserialize_message
    from star_ros.msg import PhaseEstimate, StatePrediction
    from star_ros.model import filter_init, filter_step, load_model
    from star_ros.nodes.estimator.outputs import EstimateOutputs

    class Pub:
        def __init__(self):
            self.sent = []

        def publish(self, m):
            self.sent.append(m)

    params = load_model(tiny_model).params_
    pubs = Pub(), Pub(), Pub()
    out = EstimateOutputs(*pubs, ['slow', 'fast'], ['x', 'y'], 'tiny', covariance=True)
    assert out.packed                                  # the fast path, not the fallback
    fs, rng = filter_init(params), np.random.default_rng(1)
    for k in range(4):
        res = filter_step(params, fs, rng.normal(size=2), rng.normal(size=1))
        fs = res.state
        ml = -1 if res.phase_posterior is None else int(res.phase_posterior.argmax())
        stamp = 1_234_000_000_567 + k
        out.publish_estimate(stamp, res, ml, 3, k)
        out.publish_prediction(stamp, res.predicted_mean, res.predicted_cov, 3, k)
        m = deserialize_message(pubs[0].sent[-1], PhaseEstimate)
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1234, 567 + k)
        assert m.header.frame_id == 'tiny' and list(m.phase_names) == ['slow', 'fast']
        assert list(m.posterior) == ([] if k == 0 else res.phase_posterior.tolist())
        assert list(m.prior) == res.phase_prior.tolist() and m.most_likely == ml
        assert m.switch_probability == res.switch_probability
        assert m.log_likelihood == res.log_likelihood and (m.episode, m.step) == (3, k)
        p = deserialize_message(pubs[1].sent[-1], StatePrediction)
        assert list(p.mean) == res.predicted_mean.tolist()
        assert list(p.covariance) == res.predicted_cov.ravel().tolist()
        assert list(p.state_names) == ['x', 'y'] and (p.episode, p.step) == (3, k)
    assert all(isinstance(b, bytes) for b in pubs[0].sent + pubs[1].sent)
    # exactly the CDR bytes, as an independent (strict) reader sees them: rosbags
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    ts = get_typestore(Stores.ROS2_JAZZY)
    for name in ('PhaseEstimate', 'StatePrediction'):
        text = (REPO / 'msg' / f'{name}.msg').read_text()
        ts.register(get_types_from_msg(text, f'star_ros/msg/{name}'))
    first = ts.deserialize_cdr(pubs[0].sent[0], 'star_ros/msg/PhaseEstimate')
    assert first.posterior.size == 0 and first.most_likely == -1
    assert first.header.frame_id == 'tiny'
    for raw in pubs[0].sent[1:]:
        ts.deserialize_cdr(raw, 'star_ros/msg/PhaseEstimate')
    for raw in pubs[1].sent:
        ts.deserialize_cdr(raw, 'star_ros/msg/StatePrediction')
    no_cov = EstimateOutputs(*pubs, ['slow', 'fast'], ['x', 'y'], 'tiny', covariance=False)
    no_cov.publish_prediction(5, res.predicted_mean, None, 1, 1)
    assert list(deserialize_message(pubs[1].sent[-1], StatePrediction).covariance) == []
