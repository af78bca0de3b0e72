"""Messages of one model step, built for either the rosbags typestore or rclpy (no rclpy here).

The per-step order is the one of docs/architecture.md: ``clock``, then the sensor topics for
``s_k`` (``joint_states``, ``desired_joint_states``, ``finger_torques``, ``wrench``,
``hand_pose``, ``desired_hand_pose``, ``marker_pose``), then ``command`` for ``a_k``, all stamped
``t_k``; after the physics step ``true_phase`` for transition k.

``wrench`` is the right wrist's force/torque sensor (geometry_msgs/WrenchStamped, frame
``right_palm``: the palm frame at the flange, as a wrist F/T sensor reports it; N, N m).
``desired_hand_pose`` is the Cartesian impedance controller's equilibrium pose (its
set-point), held during the step that ends at ``t_k``: ``desired_hand_pose(t_k+1) -
desired_hand_pose(t_k)`` is the action of step k (``setpoint: true`` in a task spec).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from . import hand as H
from .tasks import Observation

# relative topic name -> message type (the bags store '/' + name)
TOPICS = {
    'clock': 'rosgraph_msgs/msg/Clock',
    'joint_states': 'sensor_msgs/msg/JointState',
    'desired_joint_states': 'sensor_msgs/msg/JointState',
    'finger_torques': 'sensor_msgs/msg/JointState',
    'wrench': 'geometry_msgs/msg/WrenchStamped',
    'hand_pose': 'geometry_msgs/msg/PoseStamped',
    'desired_hand_pose': 'geometry_msgs/msg/PoseStamped',
    'marker_pose': 'geometry_msgs/msg/PoseStamped',
    'command': 'sensor_msgs/msg/JointState',
    'true_phase': 'std_msgs/msg/Int32',
}
STATE_TOPICS = ('joint_states', 'desired_joint_states', 'finger_torques', 'wrench', 'hand_pose',
                'desired_hand_pose', 'marker_pose')
FRAME = 'world'
WRENCH_FRAME = 'right_palm'      # the wrist sensor's frame (the palm link, at the flange)
# the message classes the factory builds (the ones of TOPICS and their fields)
MESSAGE_TYPES = ('builtin_interfaces/msg/Time', 'std_msgs/msg/Header', 'std_msgs/msg/Int32',
                 'sensor_msgs/msg/JointState', 'geometry_msgs/msg/PoseStamped',
                 'geometry_msgs/msg/Pose', 'geometry_msgs/msg/Point',
                 'geometry_msgs/msg/Quaternion', 'rosgraph_msgs/msg/Clock',
                 'geometry_msgs/msg/WrenchStamped', 'geometry_msgs/msg/Wrench',
                 'geometry_msgs/msg/Vector3')
JOINT_NAMES = H.all_joint_names()
FINGER_NAMES = H.finger_joint_names('left') + H.finger_joint_names('right')


class MessageFactory:
    """Message constructors keyed by type name plus the sequence-of-double conversion."""

    def __init__(self, classes: dict[str, Any], array: Callable[[Any], Any]):
        self.c = classes
        self.array = array

    @classmethod
    def from_loader(cls, load: Callable[[str], Any], array: Callable[[Any], Any]
                    ) -> 'MessageFactory':
        """Classes from ``load(type name)``, e.g. ``star_ros.nodes.runtime.import_msg`` for rclpy."""
        return cls({n: load(n) for n in MESSAGE_TYPES}, array)

    @classmethod
    def rosbags(cls) -> 'MessageFactory':
        from ..bags import typestore
        return cls.from_loader(typestore().types.__getitem__,
                               lambda x: np.asarray(x, dtype=np.float64).copy())

    def time(self, stamp_ns: int):
        return self.c['builtin_interfaces/msg/Time'](sec=int(stamp_ns // 1_000_000_000),
                                                     nanosec=int(stamp_ns % 1_000_000_000))

    def header(self, stamp_ns: int, frame_id: str = ''):
        return self.c['std_msgs/msg/Header'](stamp=self.time(stamp_ns), frame_id=frame_id)

    def joint_state(self, stamp_ns, names, position=(), velocity=(), effort=()):
        return self.c['sensor_msgs/msg/JointState'](
            header=self.header(stamp_ns), name=list(names), position=self.array(position),
            velocity=self.array(velocity), effort=self.array(effort))

    def pose(self, stamp_ns, pose):
        (x, y, z), (qx, qy, qz, qw) = pose
        c = self.c
        return c['geometry_msgs/msg/PoseStamped'](
            header=self.header(stamp_ns, FRAME),
            pose=c['geometry_msgs/msg/Pose'](
                position=c['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=float(z)),
                orientation=c['geometry_msgs/msg/Quaternion'](x=float(qx), y=float(qy),
                                                              z=float(qz), w=float(qw))))

    def wrench(self, stamp_ns, wrench):
        """``wrench`` = (fx, fy, fz, tx, ty, tz) in the sensor frame."""
        fx, fy, fz, tx, ty, tz = (float(v) for v in wrench)
        c = self.c
        v3 = c['geometry_msgs/msg/Vector3']
        return c['geometry_msgs/msg/WrenchStamped'](
            header=self.header(stamp_ns, WRENCH_FRAME),
            wrench=c['geometry_msgs/msg/Wrench'](force=v3(x=fx, y=fy, z=fz),
                                                 torque=v3(x=tx, y=ty, z=tz)))

    def clock(self, stamp_ns):
        return self.c['rosgraph_msgs/msg/Clock'](clock=self.time(stamp_ns))

    def int32(self, value):
        return self.c['std_msgs/msg/Int32'](data=int(value))

    # -- the step
    def state_messages(self, stamp_ns: int, obs: Observation, wrench) -> list[tuple[str, Any]]:
        """``[(topic, msg)]`` for the sensor topics of one state, in publishing order
        (``wrench``: the wrist sensor's reading, see ``dataset.wrist_wrench``)."""
        return [
            ('joint_states', self.joint_state(stamp_ns, JOINT_NAMES, obs.joint_position,
                                              obs.joint_velocity, obs.joint_effort)),
            ('desired_joint_states', self.joint_state(stamp_ns, FINGER_NAMES, obs.finger_desired)),
            ('finger_torques', self.joint_state(stamp_ns, FINGER_NAMES, effort=obs.finger_torque)),
            ('wrench', self.wrench(stamp_ns, wrench)),
            ('hand_pose', self.pose(stamp_ns, obs.hand_pose)),
            ('desired_hand_pose', self.pose(stamp_ns, obs.desired_hand_pose)),
            ('marker_pose', self.pose(stamp_ns, obs.marker_pose)),
        ]

    def command(self, stamp_ns: int, action_names, action) -> Any:
        return self.joint_state(stamp_ns, action_names, [float(a) for a in action])
