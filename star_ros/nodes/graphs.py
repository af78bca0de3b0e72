"""The node graphs the launch files start, as plain data (no launch, no rclpy), so that the
Popen-based live demo (star_ros/demo/live.py) starts exactly what ``sim_demo.launch.py`` does.

A :class:`NodeSpec` is one process: ``ros2 run star_ros <executable>`` ==
``python -m star_ros.nodes.<module>``, with a node name, a namespace and parameters.
"""
from __future__ import annotations

from dataclasses import dataclass, field

PHASE_TYPE = 'star_ros_interfaces/msg/PhaseEstimate'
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
    when ``bag`` is set.  The sim holds its first step until every subscriber has matched, so
    no message of the episode is lost to discovery."""
    record = bool(bag)
    nodes = [NodeSpec('estimator', 'estimator', namespace,
                      {'model_file': model_file, 'use_sim_time': True})]
    if record:
        nodes.append(NodeSpec('recorder', 'recorder', namespace,
                              {'task_spec': task_spec or task, 'output': bag,
                               'topics': [f'phase:{PHASE_TYPE}'],
                               # sim and estimator publish reliable: subscribed at start, the
                               # recorder reads `phase` before the estimator's first step
                               'qos_reliability': 'reliable'}))
    nodes.append(NodeSpec('sim', 'sim', namespace,
                          {'task': task, 'episodes': episodes, 'seed': seed,
                           'real_time_factor': float(real_time_factor),
                           'wait_for_subscribers': 2 if record else 1,
                           'wait_timeout': 30.0}))
    return nodes


def two_arms(left_model: str, right_model: str, use_sim_time: bool = False,
             params_file: str = '') -> list[NodeSpec]:
    """One estimator per arm, under /left and /right, each with its model file."""
    return [NodeSpec('estimator', 'estimator', arm,
                     {'model_file': model, 'use_sim_time': use_sim_time,
                      'hardware_id': f'{arm}_arm'})
            for arm, model in (('left', left_model), ('right', right_model))]


def launch_actions(specs, params_files=()) -> list:
    """launch_ros ``Node`` actions of ``specs`` (imported here: only launch files need it);
    ``params_files`` come first, the spec's own parameters override them."""
    from launch_ros.actions import Node
    from launch_ros.parameter_descriptions import ParameterValue
    actions = []
    for s in specs:
        # strings stay strings (a model file named 1.npz is not a number)
        params = {k: ParameterValue(v, value_type=str) if isinstance(v, str) else v
                  for k, v in s.parameters.items()}
        actions.append(Node(package='star_ros', executable=s.executable, name=s.name,
                            namespace=s.namespace or None, output='screen',
                            parameters=[*params_files, params]))
    return actions
