"""Two estimators, one per arm, under /left and /right, each with its model file:

    ros2 launch star_ros two_arms.launch.py left_model:=left.npz right_model:=right.npz \\
        [use_sim_time:=true] [params_file:=config/estimator.yaml]

Topics: /left/phase, /right/phase, ...; both statuses on /diagnostics
('/left/estimator: phase estimation', '/right/estimator: phase estimation')."""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration as L

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_PARAMS = os.path.normpath(os.path.join(HERE, '..', 'config', 'estimator.yaml'))


def _nodes(context):
    from star_ros.nodes.graphs import launch_actions, two_arms
    get = context.perform_substitution
    specs = two_arms(get(L('left_model')), get(L('right_model')),
                     use_sim_time=get(L('use_sim_time')).lower() == 'true')
    return launch_actions(specs, params_files=[get(L('params_file'))])


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('left_model', description='model file of the left arm'),
        DeclareLaunchArgument('right_model', description='model file of the right arm'),
        DeclareLaunchArgument('use_sim_time', default_value='false', choices=['true', 'false']),
        DeclareLaunchArgument('params_file', default_value=DEFAULT_PARAMS),
        OpaqueFunction(function=_nodes),
    ])
