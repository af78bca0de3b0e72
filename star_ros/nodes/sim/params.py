"""The parameter table, help text and config intro of the ``sim`` node (no rclpy, no pybullet:
``sim --help`` and the headless dataset mode stay quick)."""
from __future__ import annotations

from ..runtime import Param

__all__ = ['EXIT_LINGER', 'INTRO', 'NAME', 'PARAMS', 'SUMMARY', 'TOPICS_HELP']

NAME = 'sim'

EXIT_LINGER = 1.0     # s of wall time between the last message and the exit (episodes > 0)

PARAMS = [
    Param('task', 'string', 'push', 'Task simulated: box pushing or pepper mill.',
          choices=('push', 'mill')),
    Param('controller', 'string', 'exploration',
          'Who chooses the actions: the built-in exploration policy (publishes `command`) or an '
          'external controller (the simulator subscribes to `command` and applies, per step, the '
          'first command received after it published the state, unless stamped earlier than '
          'that state; none within command_timeout means a zero action).', choices=('exploration', 'external')),
    Param('real_time_factor', 'double', 1.0,
          'Sim time per wall time; 0 runs as fast as possible.'),
    Param('seed', 'int', 0, 'Seed of the domain randomization; episode i uses rng([seed, i]).'),
    Param('episodes', 'int', 0, 'Episodes to run before the node exits; 0 runs forever.'),
    Param('max_steps', 'int', 0,
          'Transitions per episode with the external controller, and the cap of the exploration '
          'policy (whose mill episodes end when released); 0 = task default (push 30, mill 80).'),
    Param('episode_gap', 'double', 1.0, 'Sim-time jump between episodes.', units='s'),
    Param('command_timeout', 'double', 2.0,
          'External controller: wall time to wait for a command per step.', units='s'),
    Param('publish_true_phase', 'bool', True, 'Publish the ground-truth phase on `true_phase`.'),
    Param('publish_clock', 'bool', True,
          'Publish the sim time on /clock (absolute: one clock per ROS graph). Of several '
          'simulators in one graph (two arms under /left and /right) exactly one should: two '
          'clocks would make sim time jump back and forth. Message stamps always come from '
          "this simulator's own sim time."),
    Param('qos_depth', 'int', 50, 'History depth of the publishers and the command subscription.'),
    Param('wait_for_subscribers', 'int', 0,
          'Before the first step, wait until each topic of wait_topics has at least this many '
          'matched subscriptions (0: start at once; messages published before a subscriber '
          'matched are lost to it).'),
    Param('wait_topics', 'string_array', ['marker_pose', 'command'],
          'Topics whose subscriptions wait_for_subscribers counts (`command` only when the '
          'exploration policy publishes it; `clock`, when publish_clock is set: the /clock '
          'readers, i.e. the nodes with use_sim_time).'),
    Param('wait_timeout', 'double', 30.0,
          'Longest wait for the subscribers; then the simulation starts anyway, with a warning.',
          units='s'),
    Param('executor', 'string', 'single_threaded', 'rclpy executor.',
          choices=('single_threaded', 'events')),
]


SUMMARY = """The pybullet simulator of the paper's robot (two KUKA iiwa arms with five-finger
hands): box pushing or pepper mill, with ground-truth phases, over the topics of
docs/architecture.md.  Headless: sim --dataset OUTDIR --task push|mill --episodes N --seed S."""


TOPICS_HELP = """topics (relative names, except /clock):
  publishes  /clock [rosgraph_msgs/Clock] (publish_clock), joint_states, desired_joint_states,
             finger_torques [sensor_msgs/JointState], wrench [geometry_msgs/WrenchStamped,
             frame right_palm], hand_pose, desired_hand_pose (equilibrium pose), marker_pose
             [geometry_msgs/PoseStamped], true_phase [std_msgs/Int32], command
             [sensor_msgs/JointState] (controller:=exploration)
  subscribes command [sensor_msgs/JointState] (controller:=external)"""


INTRO = """Parameters of the simulator node (ros2 run star_ros sim --ros-args --params-file config/sim.yaml).
Physical parameters (documented in star_ros/sim/README.md): physics 240 Hz, model step 0.1 s,
arm impedance push K=300 N/m D=45 N s/m, mill K=800 N/m, orientation 30 N m/rad, fingers
K~1 N m/rad D=0.02 N m s/rad; push box 3-4 kg, box-table friction 0.45-0.6; mill cap friction
0.12-0.2 N m, cap surface friction 0.8-1.0."""

