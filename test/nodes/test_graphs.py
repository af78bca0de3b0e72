"""The node graphs of the launch files and the live demo (plain data, no DDS)."""
import pytest

from star_ros.nodes.graphs import sim_demo
from star_ros.sim.messages import TOPICS
from star_ros.taskspec import load_task_spec


@pytest.mark.parametrize('task', ['push', 'mill'])
@pytest.mark.parametrize('bag', ['', 'live'])
def test_sim_demo_holds_the_sim_until_every_input_of_the_estimator_is_matched(task, bag):
    """When recording, the estimator subscribes to its inputs only once its `phase` writer
    has matched the recorder (its first 9 of 31 estimates were lost to the bag once, the
    estimator starting late); the sim waits on its writer of every topic the estimator reads
    (not two of them) for each reader, and the estimator reads them reliably, as the sim
    publishes them."""
    nodes = {n.executable: n for n in sim_demo('m.npz', task=task, bag=bag)}
    inputs = list(load_task_spec(task).topics)
    sim, est = nodes['sim'].parameters, nodes['estimator'].parameters
    assert sim['wait_topics'] == inputs and set(inputs) <= set(TOPICS)
    assert sim['wait_for_subscribers'] == (2 if bag else 1)
    assert est['input_reliability'] == 'reliable'
    assert est['wait_for_subscribers'] == (1 if bag else 0)
    assert ('recorder' in nodes) == bool(bag)
    if bag:     # subscribed on discovery: its reader is matched on its side when made
        assert nodes['recorder'].parameters['qos_reliability'] == 'auto'
    cmd = nodes['sim'].command('python')
    assert f"wait_topics:=[{','.join(repr(t) for t in inputs)}]" in cmd
