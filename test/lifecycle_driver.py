"""Test helper process: drive a managed node through its lifecycle services.

    python test/lifecycle_driver.py NODE OPS_JSON

OPS: ["get"] | ["configure"|"activate"|"deactivate"|"cleanup"|"shutdown"] |
["set", name, value] | ["count", "pub"|"sub", topic, expected]  (waits up to 10 s for the
graph to show `expected`); prints one JSON list of results.
"""
import json
import sys
import time

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter

TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'shutdown': Transition.TRANSITION_INACTIVE_SHUTDOWN}


def main():
    target, ops = sys.argv[1], json.loads(sys.argv[2])
    rclpy.init()
    node = Node('lifecycle_driver')

    def call(srv, name, req):
        cli = node.create_client(srv, f'{target}/{name}')
        assert cli.wait_for_service(timeout_sec=15), f'{target}/{name} not available'
        fut = cli.call_async(req)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=15)
        return fut.result()
    out = []
    for op in ops:
        if op[0] == 'get':
            out.append(['get', call(GetState, 'get_state', GetState.Request()).current_state.label])
        elif op[0] in TRANSITIONS:
            req = ChangeState.Request()
            req.transition.id = TRANSITIONS[op[0]]
            out.append([op[0], call(ChangeState, 'change_state', req).success])
        elif op[0] == 'set':
            req = SetParameters.Request(parameters=[Parameter(op[1], value=op[2])
                                                    .to_parameter_msg()])
            r = call(SetParameters, 'set_parameters', req).results[0]
            out.append(['set', r.successful, r.reason])
        elif op[0] == 'count':
            count = node.count_publishers if op[1] == 'pub' else node.count_subscribers
            end = time.monotonic() + 10
            while count(op[2]) != op[3] and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            out.append(['count', op[1], op[2], count(op[2])])
    print(json.dumps(out))
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
