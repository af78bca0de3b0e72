"""Two estimators, one per arm, under /left and /right, each with its model file:

    ros2 launch star_ros two_arms.launch.py left_model:=left.npz right_model:=right.npz \\
        [use_sim_time:=true] [params_file:=config/estimator.yaml] [respawn:=true]

Topics: /left/phase, /right/phase, ...; both statuses on /diagnostics
('/left/estimator: phase estimation', '/right/estimator: phase estimation').  Both are
required: if one exits the launch ends with its reason (``respawn:=true``: a crashed one is
restarted)."""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration as L

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_PARAMS = os.path.normpath(os.path.join(HERE, '..', 'config', 'estimator.yaml'))


def _nodes(context):
    from star_ros.nodes.graphs import launch_actions, two_arms
    from star_ros.nodes.launching import as_bool
    get = context.perform_substitution
    specs = two_arms(get(L('left_model')), get(L('right_model')),
                     use_sim_time=as_bool(get(L('use_sim_time')), 'use_sim_time'))
    return launch_actions(specs, params_files=[get(L('params_file'))],
                          respawn=as_bool(get(L('respawn')), 'respawn'),
                          respawn_delay=float(get(L('respawn_delay'))))


def generate_launch_description():
    from star_ros.nodes.launching import respawn_arguments, use_sim_time_argument
    return LaunchDescription([
        DeclareLaunchArgument('left_model', description='model file of the left arm'),
        DeclareLaunchArgument('right_model', description='model file of the right arm'),
        use_sim_time_argument(),
        DeclareLaunchArgument('params_file', default_value=DEFAULT_PARAMS,
                              description='estimator parameter file of both arms'),
        *respawn_arguments(),
        OpaqueFunction(function=_nodes),
    ])
