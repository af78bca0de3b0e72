"""The executables (setup.py's console scripts, ``ros2 run star_ros <exe>``).

Each imports its module only when run, so that a Python package that is not installed,
whether its import fails with the module or later (numba when the model's kernels compile,
rosbags when a bag is opened), ends the program with ONE line naming the package and how to
install it, exit status 2, instead of a traceback:

    estimator: error: Python package numba is not installed (pip install numba; rosdep key python3-numba)

This module imports nothing beyond the standard library.
"""
from __future__ import annotations

import importlib
import sys

__all__ = ['missing_package_line', 'require_packages', 'bag_repair', 'controller', 'estimator',
           'lifecycle_estimator', 'recorder', 'sim', 'trainer']

# import name -> (pip requirement, rosdep key or '' when rosdep has none)
INSTALL = {
    'numpy': ('numpy', 'python3-numpy'),
    'scipy': ('scipy', 'python3-scipy'),
    'numba': ('numba', 'python3-numba'),
    'llvmlite': ('numba', 'python3-numba'),
    'yaml': ('pyyaml', 'python3-yaml'),
    'rosbags': ('rosbags', 'python3-rosbags-pip'),
    'pybullet': ('pybullet', 'python3-pybullet-pip'),
    'pybullet_data': ('pybullet', 'python3-pybullet-pip'),
    'threadpoolctl': ('threadpoolctl', ''),
    'dask': ('dask[distributed]', ''),
    'distributed': ('dask[distributed]', ''),
    'matplotlib': ('matplotlib', 'python3-matplotlib'),
    'rclpy': ('ros-jazzy-rclpy', 'rclpy'),
}


def missing_package_line(prog: str, exc: ModuleNotFoundError) -> str:
    """The one-line error of ``prog`` for a module that could not be imported."""
    name = (exc.name or str(exc)).split('.')[0]
    if (exc.name or '').startswith('star_ros.msg'):
        return (f'{prog}: error: the messages of star_ros (star_ros.msg) are not built '
                f'(colcon build, or make venv)')
    pip, key = INSTALL.get(name, (name, ''))
    how = f'pip install {pip}' + (f'; rosdep key {key}' if key else '')
    if name.startswith('ros_') or name.endswith('_msgs'):
        how = f'the ROS 2 package {name}: apt install ros-jazzy-{name.replace("_", "-")} ' \
              f'or pip install ros-jazzy-{name.replace("_", "-")}'
    return f'{prog}: error: Python package {name} is not installed ({how})'


def require_packages(*names: str) -> None:
    """ModuleNotFoundError for the first of ``names`` that is not installed, without importing
    any (for what a node imports only later, e.g. numba when the model's kernels compile)."""
    import importlib.util
    for name in names:
        if importlib.util.find_spec(name) is None:
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)


def _run(prog: str, module: str) -> int:
    try:
        return importlib.import_module(module).main()
    except ModuleNotFoundError as exc:
        print(missing_package_line(prog, exc), file=sys.stderr)
        return 2


def estimator() -> int:
    return _run('estimator', 'star_ros.nodes.estimator.node')


def lifecycle_estimator() -> int:
    return _run('lifecycle_estimator', 'star_ros.nodes.estimator.lifecycle')


def trainer() -> int:
    return _run('trainer', 'star_ros.nodes.trainer')


def evaluate() -> int:
    return _run('evaluate', 'star_ros.nodes.evaluate')


def recorder() -> int:
    return _run('recorder', 'star_ros.nodes.recorder')


def sim() -> int:
    return _run('sim', 'star_ros.nodes.sim.command')


def controller() -> int:
    return _run('controller', 'star_ros.nodes.controller')


def bag_repair() -> int:
    return _run('bag_repair', 'star_ros.bags.repair')
