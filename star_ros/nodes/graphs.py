"""The node graphs the launch files start, as plain data (no launch, no rclpy), so that the
Popen-based live demo (star_ros/demo/live.py) starts exactly what ``sim_demo.launch.py`` does.

A :class:`NodeSpec` is one process: ``ros2 run star_ros <executable>`` ==
``python -m star_ros.nodes.<module>``, with a node name, a namespace and parameters.
"""
from __future__ import annotations

from dataclasses import dataclass, field

PHASE_TYPE = 'star_ros/msg/PhaseEstimate'
MODULES = {'estimator': 'estimator', 'lifecycle_estimator': 'estimator.lifecycle',
           'sim': 'sim', 'recorder': 'recorder', 'trainer': 'trainer'}


@dataclass(frozen=True)
class NodeSpec:
    executable: str
    name: str
    namespace: str = ''
    parameters: dict = field(default_factory=dict)

    @property
    def module(self) -> str:
        return f'star_ros.nodes.{MODULES[self.executable]}'

    def command(self, python: str) -> list[str]:
        """The command line of this node as ``python -m`` (what live.py runs)."""
        args = [python, '-m', self.module, '--ros-args', '-r', f'__node:={self.name}']
        if self.namespace:
            args += ['-r', f'__ns:=/{self.namespace.strip("/")}']
        for key, value in self.parameters.items():
            args += ['-p', f'{key}:={_arg(value)}']
        return args


def _arg(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(f"'{v}'" for v in value) + ']'     # YAML: quoted items
    return str(value)


def sim_demo(model_file: str, task: str = 'push', seed: int = 0, episodes: int = 1,
             real_time_factor: float = 2.0, bag: str = '', task_spec: str = '',
             namespace: str = '') -> list[NodeSpec]:
    """sim + estimator (sim time) + a recorder of the inputs, the ground truth and ``phase``
    when ``bag`` is set, started in any order: nothing of the episode is lost to discovery.
    The recorder subscribes at start; the estimator subscribes to its inputs once its
    ``phase`` writer has matched the recorder (``wait_for_subscribers``: an estimate published
    before was lost to the bag, 9 of 31 once when the estimator started late); the sim holds
    its first step until its writer of every topic the estimator reads has matched each
    reader (``wait_topics``: all of them, not two), and the estimator reads them reliably as
    the sim publishes them (what a reader misses to congestion is then sent again)."""
    from star_ros.taskspec import load_task_spec
    inputs = list(load_task_spec(task_spec or task).topics)
    record = bool(bag)
    nodes = [NodeSpec('estimator', 'estimator', namespace,
                      {'model_file': model_file, 'use_sim_time': True,
                       'input_reliability': 'reliable',
                       'wait_for_subscribers': 1 if record else 0})]
    if record:
        nodes.append(NodeSpec('recorder', 'recorder', namespace,
                              {'task_spec': task_spec or task, 'output': bag,
                               'topics': [f'phase:{PHASE_TYPE}'],
                               # subscribed when the publisher appears (auto): a reader made
                               # after its writer was discovered is matched on its side at
                               # once, so the writer's match (what the waits count) is the
                               # second half of the handshake, not the first
                               'qos_reliability': 'auto'}))
    nodes.append(NodeSpec('sim', 'sim', namespace,
                          {'task': task, 'episodes': episodes, 'seed': seed,
                           'real_time_factor': float(real_time_factor),
                           'wait_for_subscribers': 2 if record else 1,
                           'wait_topics': inputs, 'wait_timeout': 30.0}))
    return nodes


def two_arms(left_model: str, right_model: str, use_sim_time: bool = False,
             params_file: str = '') -> list[NodeSpec]:
    """One estimator per arm, under /left and /right, each with its model file."""
    return [NodeSpec('estimator', 'estimator', arm,
                     {'model_file': model, 'use_sim_time': use_sim_time,
                      'hardware_id': f'{arm}_arm'})
            for arm, model in (('left', left_model), ('right', right_model))]


def launch_actions(specs, params_files=(), respawn: bool = False, respawn_delay: float = 2.0,
                   autostart: bool = False, stop_order: tuple = ()) -> list:
    """launch_ros actions of ``specs`` (imported here: only launch files need it);
    ``params_files`` come first, the spec's own parameters override them.  Every node is
    required: when one exits the launch ends with its reason, unless ``respawn`` restarts a
    crashed one (launching.node_action).  ``stop_order`` (node names): when one of them
    finishes, the next is stopped, and the last one's end ends the launch.  A
    ``lifecycle_estimator`` is a ``LifecycleNode``, configured and activated by launch when
    ``autostart``."""
    from launch_ros.parameter_descriptions import ParameterValue
    from .launching import autostart as autostart_actions
    from .launching import node_action
    actions, nodes, then = [], {}, {}
    for s in specs:
        # strings stay strings (a model file named 1.npz is not a number)
        params = {k: ParameterValue(v, value_type=str) if isinstance(v, str) else v
                  for k, v in s.parameters.items()}
        managed = s.executable == 'lifecycle_estimator'
        then[s.name] = {}
        node, watch = node_action(executable=s.executable, name=s.name,
                                  namespace=s.namespace or '', managed=managed,
                                  parameters=[*params_files, params],
                                  respawn=respawn, respawn_delay=respawn_delay,
                                  then=then[s.name])
        nodes[s.name] = node
        actions += [node, watch]
        if managed and autostart:
            actions += autostart_actions(node)
    order = [n for n in stop_order if n in nodes]
    for first, second in zip(order, order[1:]):
        then[first].update(action=nodes[second], label=second)
    return actions


SIM_DEMO_STOP_ORDER = ('sim', 'estimator', 'recorder')   # data flow: nothing left in between
