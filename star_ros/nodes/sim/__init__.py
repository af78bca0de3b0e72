"""``ros2 run star_ros sim``: the pybullet simulator over ROS 2, or headless straight to bags.

``command`` is the executable (``main``; ``--dataset`` runs the headless mode, which imports
no rclpy), ``params`` its parameter table, ``node`` the rclpy node :class:`SimNode`
(``from star_ros.nodes.sim import SimNode``: imported on first use, so that the headless mode
never imports rclpy on machines without ROS).
"""
from .command import dataset_main, main
from .params import EXIT_LINGER, INTRO, NAME, PARAMS, SUMMARY, TOPICS_HELP

__all__ = ['EXIT_LINGER', 'INTRO', 'NAME', 'PARAMS', 'SUMMARY', 'SimNode', 'TOPICS_HELP',
           'dataset_main', 'main']


def __getattr__(name):
    if name == 'SimNode':
        from .node import SimNode
        return SimNode
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
