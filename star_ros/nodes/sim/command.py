"""``sim``: the pybullet simulator over ROS 2, or headless straight to rosbag2 bags.

ROS bridge::

    ros2 run star_ros sim --ros-args -p task:=push [-p controller:=external] [-p real_time_factor:=0]

publishes ``/clock`` (absolute, whatever the namespace: rclpy's time source listens there;
``publish_clock:=false`` for all but one of several simulators in a graph) and, relative to
the namespace, ``joint_states``, ``desired_joint_states``, ``finger_torques``, ``wrench``,
``hand_pose``, ``desired_hand_pose`` (the impedance controller's equilibrium pose),
``marker_pose``, ``command`` (when the built-in exploration policy drives) and ``true_phase``
in the per-step order of docs/architecture.md, and subscribes to ``command`` when
``controller:=external``.  :class:`SimNode` (``from star_ros.nodes.sim import SimNode``) is an
ordinary ``rclpy`` node: subclass it, or run several in one process
(``SimNode(namespace='left')``).

Headless dataset mode (no rclpy is imported)::

    sim --dataset OUTDIR --task push --episodes 20 --seed 0 [--storage sqlite3|mcap]

writes one bag per episode (``star_ros.sim.dataset.write_dataset``).
"""
from __future__ import annotations

import argparse
import sys
import time

from ..runtime import StartupError, node_main
from .params import INTRO, NAME, PARAMS, SUMMARY, TOPICS_HELP

__all__ = ['dataset_main', 'main']


def dataset_main(argv) -> int:
    parser = argparse.ArgumentParser(prog='sim', description='Headless dataset mode of the simulator.')
    parser.add_argument('--dataset', required=True, metavar='OUTDIR', help='output directory')
    parser.add_argument('--task', choices=('push', 'mill'), default='push')
    parser.add_argument('--episodes', type=int, default=20)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--first-episode', type=int, default=0,
                        help='index of the first episode (episode i uses rng([seed, i]))')
    parser.add_argument('--storage', choices=('sqlite3', 'mcap'), default='sqlite3')
    args = parser.parse_args(argv)
    from ...sim.dataset import write_dataset
    t0 = time.perf_counter()
    try:
        paths = write_dataset(args.dataset, args.task, args.episodes, args.seed,
                              storage=args.storage, first_index=args.first_episode)
    except Exception as exc:
        print(f'sim: error: {exc}', file=sys.stderr)
        return 1
    dt = time.perf_counter() - t0
    print(f'sim: wrote {len(paths)} {args.task} episode bag(s) to {args.dataset} in {dt:.2f} s')
    return 0



def main(argv=None) -> int:
    argv = list(sys.argv if argv is None else argv)
    if '--dataset' in argv[1:]:
        return dataset_main(argv[1:])

    def build():
        from .node import SimNode
        try:
            return SimNode()
        except (ValueError, OSError) as exc:
            raise StartupError(str(exc)) from exc
    return node_main(NAME, SUMMARY, PARAMS, TOPICS_HELP, build, argv, INTRO)



if __name__ == '__main__':
    sys.exit(main())
