"""Launch the phase-aware controller (ros2 launch star_ros controller.launch.py model_file:=M.npz).

Arguments: model_file (required), params_file (default: the installed config/controller.yaml),
goal (e.g. "[0.72]"; empty: wait for the goal topic), namespace, use_sim_time (default false, as
in every launch file of star_ros; true: stamps and diagnostics on the simulator's /clock),
respawn, respawn_delay.  The controller is required: if it exits (a model it refuses) the
launch ends with its reason.  With the simulator:

    ros2 run star_ros sim --ros-args -p task:=push -p controller:=external -p real_time_factor:=0
    ros2 launch star_ros controller.launch.py model_file:=push_star.npz goal:="[0.72]" use_sim_time:=true
"""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration


def _default_params_file() -> str:
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory('star_ros'), 'config', 'controller.yaml')
    except Exception:        # not installed (a source checkout): the file next to this one
        return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                            'config', 'controller.yaml')


def controller_overrides(model_file: str, use_sim_time: str, goal: str) -> dict:
    """The parameters the launch arguments set (over the parameter file)."""
    from star_ros.nodes.launching import as_bool
    overrides = {'model_file': model_file, 'use_sim_time': as_bool(use_sim_time, 'use_sim_time')}
    if goal.strip():
        import yaml
        values = yaml.safe_load(goal)
        overrides['goal'] = [float(v) for v in (values if isinstance(values, list) else [values])]
    return overrides


def _controller(context):
    overrides = controller_overrides(*(LaunchConfiguration(n).perform(context)
                                       for n in ('model_file', 'use_sim_time', 'goal')))
    from star_ros.nodes.launching import as_bool, node_action
    get = {n: LaunchConfiguration(n).perform(context)
           for n in ('namespace', 'params_file', 'respawn', 'respawn_delay')}
    return node_action(executable='controller', name='controller', namespace=get['namespace'],
                       parameters=[get['params_file'], overrides],
                       respawn=as_bool(get['respawn'], 'respawn'),
                       respawn_delay=float(get['respawn_delay']))


def generate_launch_description():
    from star_ros.nodes.launching import respawn_arguments, use_sim_time_argument
    return LaunchDescription([
        DeclareLaunchArgument('model_file', description='model file written by the trainer (.npz)'),
        DeclareLaunchArgument('params_file', default_value=_default_params_file(),
                              description='controller parameter file'),
        DeclareLaunchArgument('goal', default_value='',
                              description='initial goal, e.g. "[0.72]" (empty: the goal topic)'),
        DeclareLaunchArgument('namespace', default_value='', description='node namespace'),
        use_sim_time_argument(),
        *respawn_arguments(),
        OpaqueFunction(function=_controller),
    ])
