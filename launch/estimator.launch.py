"""One estimator: ``ros2 launch star_ros estimator.launch.py model_file:=push.npz
[namespace:=left] [use_sim_time:=true] [params_file:=my_estimator.yaml] [managed:=true]``.

``managed:=true`` starts the lifecycle variant (unconfigured; ``ros2 lifecycle set
/<ns>/estimator configure`` then ``activate``)."""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_PARAMS = os.path.join(HERE, '..', 'config', 'estimator.yaml')   # source or share/


def _nodes(context):
    from star_ros.nodes.graphs import NodeSpec, launch_actions
    get = context.perform_substitution
    from launch.substitutions import LaunchConfiguration as L
    exe = 'lifecycle_estimator' if get(L('managed')).lower() == 'true' else 'estimator'
    spec = NodeSpec(exe, 'estimator', get(L('namespace')),
                    {'model_file': get(L('model_file')),
                     'use_sim_time': get(L('use_sim_time')).lower() == 'true'})
    return launch_actions([spec], params_files=[get(L('params_file'))])


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('model_file', description='model file written by the trainer'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics (e.g. left)'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              choices=['true', 'false'], description='follow /clock'),
        DeclareLaunchArgument('params_file', default_value=os.path.normpath(DEFAULT_PARAMS),
                              description='estimator parameter file (config/estimator.yaml)'),
        DeclareLaunchArgument('managed', default_value='false', choices=['true', 'false'],
                              description='the lifecycle estimator instead of the plain one'),
        OpaqueFunction(function=_nodes),
    ])
