"""The live demo graph: sim + estimator (sim time) + optional recorder, exactly the nodes
star_ros/demo/live.py starts (both build them with star_ros.nodes.graphs.sim_demo).

    ros2 launch star_ros sim_demo.launch.py model_file:=push.npz [bag:=bags/live]
        [task:=push] [seed:=5000] [episodes:=1] [real_time_factor:=2.0] [namespace:=left]

The launch ends when the simulator has played its episodes: then the estimator is stopped
(SIGINT: it drains what it has received), then the recorder (it drains and closes the bag), so
the bag holds every estimate.  Every node is required: one that exits
(a model file the estimator refuses) ends the launch with its reason.  The graph runs on the
simulator's /clock: ``use_sim_time`` is accepted (true) for uniformity; false is refused.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration as L

ARGS = {'model_file': (None, 'model file written by the trainer for this task'),
        'task': ('push', 'simulated task: push or mill'),
        'seed': ('0', 'simulator seed (the demo plays seed + 5000, held out)'),
        'episodes': ('1', 'episodes before the simulator exits and the launch ends '
                          '(0: forever)'),
        'real_time_factor': ('2.0', 'sim time per wall time'),
        'bag': ('', 'record inputs, ground truth and phase to this bag (empty: no recorder)'),
        'namespace': ('', 'namespace of all three nodes')}


def _nodes(context):
    from star_ros.nodes.graphs import SIM_DEMO_STOP_ORDER, launch_actions, sim_demo
    from star_ros.nodes.launching import as_bool
    get = {k: context.perform_substitution(L(k)) for k in ARGS}
    if not as_bool(context.perform_substitution(L('use_sim_time')), 'use_sim_time'):
        raise ValueError('launch argument use_sim_time: the simulator demo runs on the '
                         "simulator's /clock (use_sim_time:=true)")
    return launch_actions(sim_demo(get['model_file'], task=get['task'], seed=int(get['seed']),
                                   episodes=int(get['episodes']),
                                   real_time_factor=float(get['real_time_factor']),
                                   bag=get['bag'], namespace=get['namespace']),
                          stop_order=SIM_DEMO_STOP_ORDER)


def generate_launch_description():
    from star_ros.nodes.launching import use_sim_time_argument
    args = [DeclareLaunchArgument(k, description=d) if v is None else
            DeclareLaunchArgument(k, default_value=v, description=d) for k, (v, d) in ARGS.items()]
    return LaunchDescription([*args, use_sim_time_argument('true'),
                              OpaqueFunction(function=_nodes)])
