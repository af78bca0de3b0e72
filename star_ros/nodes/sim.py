"""``sim``: the pybullet simulator over ROS 2, or headless straight to rosbag2 bags.

ROS bridge::

    ros2 run star_ros sim --ros-args -p task:=push [-p controller:=external] [-p real_time_factor:=0]

publishes (relative names) ``clock``, ``joint_states``, ``desired_joint_states``,
``finger_torques``, ``hand_pose``, ``desired_hand_pose``, ``marker_pose``, ``command`` (when
the built-in exploration policy drives) and ``true_phase`` in the per-step order of
docs/architecture.md, and subscribes to ``command`` when ``controller:=external``.

Headless dataset mode (no rclpy is imported)::

    sim --dataset OUTDIR --task push --episodes 20 --seed 0 [--storage sqlite3|mcap]

writes one bag per episode (``star_ros.sim.dataset.write_dataset``).
"""
from __future__ import annotations

import argparse
import sys
import time

from ._common import Param, StartupError, declare_parameters, node_main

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
          'Publish the sim time on /clock (absolute, whatever the namespace); false for all '
          'but one of several simulators in one graph (e.g. two arms under /left and /right).'),
    Param('qos_depth', 'int', 50, 'History depth of the publishers and the command subscription.'),
    Param('wait_for_subscribers', 'int', 0,
          'Before the first step, wait until each topic of wait_topics has at least this many '
          'matched subscriptions (0: start at once; messages published before a subscriber '
          'matched are lost to it).'),
    Param('wait_topics', 'string_array', ['marker_pose', 'command'],
          'Topics whose subscriptions wait_for_subscribers counts (`command` only when the '
          'exploration policy publishes it).'),
    Param('wait_timeout', 'double', 30.0,
          'Longest wait for the subscribers; then the simulation starts anyway, with a warning.',
          units='s'),
    Param('executor', 'string', 'single_threaded', 'rclpy executor.',
          choices=('single_threaded', 'events')),
]

SUMMARY = """The pybullet simulator of the paper's robot (two KUKA iiwa arms with five-finger
hands): box pushing or pepper mill, with ground-truth phases, over the topics of
docs/architecture.md.  Headless: sim --dataset OUTDIR --task push|mill --episodes N --seed S."""

TOPICS_HELP = """topics (relative names):
  publishes  clock [rosgraph_msgs/Clock], joint_states, desired_joint_states, finger_torques
             [sensor_msgs/JointState], hand_pose, desired_hand_pose, marker_pose
             [geometry_msgs/PoseStamped], true_phase [std_msgs/Int32], command
             [sensor_msgs/JointState] (controller:=exploration)
  subscribes command [sensor_msgs/JointState] (controller:=external)"""

INTRO = """Parameters of the simulator node (ros2 run star_ros sim --ros-args --params-file config/sim.yaml).
Physical parameters (documented in star_ros/sim/README.md): physics 240 Hz, model step 0.1 s,
arm impedance push K=300 N/m D=45 N s/m, mill K=800 N/m, orientation 30 N m/rad, fingers
K~1 N m/rad D=0.02 N m s/rad; push box 3-4 kg, box-table friction 0.45-0.6; mill cap friction
0.12-0.2 N m, cap surface friction 0.8-1.0."""


def make_node():
    """The rclpy node (built here so that importing this module never imports rclpy)."""
    from rclpy.node import Node

    from ._common import import_msg, input_qos, output_qos
    from ..assembler import stamp_of
    from ..sim.dataset import FIRST_STAMP_NS, STEP_NS, episode_rng, get_task, policy_view
    from ..sim.messages import TOPICS, MessageFactory
    from ..sim.policy import DEFAULT_MAX_STEPS, ZERO_ACTION, make_policy
    from ..sim.scene import MODEL_DT
    from ..sim.tasks import ACTION_NAMES

    wait = object()         # no action yet: the external controller has not answered

    class _SimNode(Node):
        def __init__(self):
            super().__init__(NAME)
            self.p = declare_parameters(self, PARAMS)
            self.task = get_task(self.p['task'])
            self.f = MessageFactory.from_loader(import_msg, lambda x: [float(v) for v in x])
            qos = output_qos(self.p['qos_depth'])
            self.external = self.p['controller'] == 'external'
            self.pubs = {}
            for topic, msgtype in TOPICS.items():
                if topic == 'command' and self.external:
                    continue
                if topic == 'true_phase' and not self.p['publish_true_phase']:
                    continue
                if topic == 'clock' and not self.p['publish_clock']:
                    continue
                # rclpy's time source listens on /clock: never namespaced
                self.pubs[topic] = self.create_publisher(
                    import_msg(msgtype), '/clock' if topic == 'clock' else topic, qos)
            self.last_command = None
            if self.external:
                self.create_subscription(import_msg(TOPICS['command']), 'command',
                                         self._on_command, input_qos(self.p['qos_depth'],
                                                                     'reliable'))
            self.action_names = list(ACTION_NAMES[self.p['task']])
            self.max_steps = self.p['max_steps'] or DEFAULT_MAX_STEPS[self.p['task']]
            self.clock_ns = FIRST_STAMP_NS
            self.episode = 0
            self.activity = 0
            self.stats = {'episodes': 0, 'steps': 0, 'command_timeouts': 0, 'stale_commands': 0}
            self._start_episode()
            rtf = float(self.p['real_time_factor'])
            self.period = MODEL_DT / rtf if rtf > 0 else 0.001
            self.timer = None
            self.wait_start = time.monotonic()
            self.matched_since = None
            self.wait_timer = self.create_timer(0.05, self._wait_subscribers)
            self.get_logger().info(
                f'task {self.p["task"]}, controller {self.p["controller"]}, '
                f'real_time_factor {rtf:g}, seed {self.p["seed"]}')

        def _wait_subscribers(self):
            n = self.p['wait_for_subscribers']
            topics = [t for t in self.p['wait_topics'] if t in self.pubs]
            counts = {t: self.pubs[t].get_subscription_count() for t in topics}
            ready = n <= 0 or all(c >= n for c in counts.values())
            now = time.monotonic()
            if ready and self.matched_since is None:
                self.matched_since = now
            if ready and now - self.matched_since < (0.3 if n > 0 else 0.0):
                return                # let the matched readers settle before the first message
            if not ready and now - self.wait_start < self.p['wait_timeout']:
                return
            if not ready:
                self.get_logger().warning(f'starting without all subscribers: {counts} '
                                          f'(wanted {n} each)')
            self.wait_timer.cancel()
            self.timer = self.create_timer(self.period, self._tick)

        # -- episode machinery
        def _start_episode(self):
            self.rng = episode_rng(self.p['seed'], self.episode)
            self.info = self.task.reset(self.rng)
            self.policy = make_policy(self.p['task'], self.rng, self.max_steps)
            self.k = 0
            self.waiting_since = None
            self.get_logger().info(f'episode {self.episode} (seed {self.p["seed"]}): '
                                   + ', '.join(f'{k}={v:.4g}' for k, v in self.info.items()
                                               if isinstance(v, float)))

        def _on_command(self, msg):
            self.last_command = msg
            self.activity += 1
            if self.waiting_since is not None and self.timer is not None:
                self._tick()          # act at once; the next state waits for the next tick

        def _publish_state(self):
            """State s_k: the clock and the sensor topics; then wait for its action."""
            t = self.clock_ns
            if 'clock' in self.pubs:
                self.pubs['clock'].publish(self.f.clock(t))
            self.obs = self.task.observe()
            for topic, msg in self.f.state_messages(t, self.obs):
                self.pubs[topic].publish(msg)
            self.last_command = None
            self.waiting_since = time.monotonic()

        def _external_action(self):
            """The external controller's answer to the current state, ``wait``, or None at
            the end of the episode."""
            if self.k >= self.max_steps:
                return None
            msg, self.last_command = self.last_command, None
            if msg is not None:
                if 0 < stamp_of(msg) < self.clock_ns:
                    self.stats['stale_commands'] += 1     # answers an earlier state: ignored
                else:
                    values = dict(zip(msg.name, msg.position))
                    return tuple(float(values.get(n, 0.0)) for n in self.action_names)
            if time.monotonic() - self.waiting_since < self.p['command_timeout']:
                return wait
            self.stats['command_timeouts'] += 1
            return ZERO_ACTION

        def _policy_action(self):
            """The exploration policy's action (published on ``command``), None at the end."""
            action = self.policy(self.k, policy_view(self.task, self.obs))
            self.pubs['command'].publish(
                self.f.command(self.clock_ns, self.action_names,
                               ZERO_ACTION if action is None else action))
            return action

        def _tick(self):
            if self.waiting_since is None:
                self._publish_state()
                if self.external:
                    return              # the answer comes with a command (or the timeout)
            action = self._external_action() if self.external else self._policy_action()
            if action is wait:
                return
            self.waiting_since = None
            if action is None:          # the episode ends with its last state (zero command)
                self._end_episode()
                return
            res = self.task.apply(action)
            self.k += 1
            self.stats['steps'] += 1
            self.clock_ns += STEP_NS
            if 'true_phase' in self.pubs:
                self.pubs['true_phase'].publish(self.f.int32(res.phase))
            self.activity += 1

        def _end_episode(self):
            self.stats['episodes'] += 1
            self.episode += 1
            if self.p['episodes'] and self.episode >= self.p['episodes']:
                self.get_logger().info(f'done: {self.stats}')
                self.timer.cancel()
                # linger a little so that subscribers get the last messages, then exit
                self.create_timer(EXIT_LINGER, self._exit)
                return
            self.clock_ns += STEP_NS + int(round(self.p['episode_gap'] * 1e9))
            self._start_episode()

        def _exit(self):
            raise SystemExit(0)

        def close(self):
            pass

    return _SimNode()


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
    from ..sim.dataset import write_dataset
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
        try:
            return make_node()
        except (ValueError, OSError) as exc:
            raise StartupError(str(exc)) from exc
    return node_main(NAME, SUMMARY, PARAMS, TOPICS_HELP, build, argv, INTRO)


if __name__ == '__main__':
    sys.exit(main())
