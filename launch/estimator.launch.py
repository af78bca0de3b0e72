"""One estimator:

    ros2 launch star_ros estimator.launch.py model_file:=push.npz [namespace:=left]
        [use_sim_time:=true] [params_file:=my_estimator.yaml] [managed:=true [autostart:=true]]
        [respawn:=true [respawn_delay:=2.0]]

``managed:=true`` starts the lifecycle variant with launch_ros' ``LifecycleNode``
(unconfigured; ``ros2 lifecycle set /<ns>/estimator configure`` then ``activate``, or
``autostart:=true``).  The estimator is required: if it exits (a model file it refuses, exit
status 2) the launch ends with its reason; ``respawn:=true`` restarts it after a crash."""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_PARAMS = os.path.join(HERE, '..', 'config', 'estimator.yaml')   # source or share/


def _nodes(context):
    from launch.substitutions import LaunchConfiguration as L
    from star_ros.nodes.graphs import NodeSpec, launch_actions
    from star_ros.nodes.launching import as_bool
    get = {k: context.perform_substitution(L(k)) for k in (
        'model_file', 'namespace', 'use_sim_time', 'params_file', 'managed', 'autostart',
        'respawn', 'respawn_delay')}
    exe = 'lifecycle_estimator' if as_bool(get['managed'], 'managed') else 'estimator'
    spec = NodeSpec(exe, 'estimator', get['namespace'],
                    {'model_file': get['model_file'],
                     'use_sim_time': as_bool(get['use_sim_time'], 'use_sim_time')})
    return launch_actions([spec], params_files=[get['params_file']],
                          respawn=as_bool(get['respawn'], 'respawn'),
                          respawn_delay=float(get['respawn_delay']),
                          autostart=as_bool(get['autostart'], 'autostart'))


def generate_launch_description():
    from star_ros.nodes.launching import respawn_arguments, use_sim_time_argument
    return LaunchDescription([
        DeclareLaunchArgument('model_file', description='model file written by the trainer'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics (e.g. left)'),
        use_sim_time_argument(),
        DeclareLaunchArgument('params_file', default_value=os.path.normpath(DEFAULT_PARAMS),
                              description='estimator parameter file (config/estimator.yaml)'),
        DeclareLaunchArgument('managed', default_value='false',
                              description='the lifecycle estimator (LifecycleNode) instead of '
                                          'the plain one: true or false'),
        DeclareLaunchArgument('autostart', default_value='false',
                              description='managed:=true only: configure and activate it at '
                                          'start: true or false'),
        *respawn_arguments(),
        OpaqueFunction(function=_nodes),
    ])
