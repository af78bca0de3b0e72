"""The simulator node, :class:`SimNode` (``ros2 run star_ros sim``).

The parameter table, the command line and the headless dataset mode are in
``star_ros.nodes.sim``, which imports neither rclpy nor pybullet (``--help`` is quick, and
datasets are written on machines without ROS); ``star_ros.nodes.sim.SimNode`` is this class.
"""
from __future__ import annotations

import time

from rclpy.node import Node

from ...assembler import stamp_of
from ...sim.dataset import (FIRST_STAMP_NS, STEP_NS, episode_rng, policy_view, wrist_sensor,
                           wrist_wrench)
from ...sim.messages import TOPICS, MessageFactory
from ...sim.policy import DEFAULT_MAX_STEPS, ZERO_ACTION, make_policy
from ...sim.scene import MODEL_DT
from ...sim.tasks import ACTION_NAMES, make_task
from ..runtime import declare_parameters, import_msg, input_qos, output_qos
from .params import EXIT_LINGER, NAME, PARAMS

__all__ = ['SimNode']

_WAIT = object()         # no action yet: the external controller has not answered


class SimNode(Node):
    """The simulator as an rclpy node (parameters: :data:`PARAMS`)."""

    def __init__(self, node_name: str = NAME, **node_kwargs):
        """``node_kwargs`` go to ``rclpy.node.Node`` (namespace, parameter_overrides, ...)."""
        super().__init__(node_name, **node_kwargs)
        self.p = declare_parameters(self, PARAMS)
        self.task = make_task(self.p['task'])    # its own physics client
        self.f = MessageFactory.from_loader(import_msg, lambda x: [float(v) for v in x])
        qos = output_qos(self.p['qos_depth'])
        self.external = self.p['controller'] == 'external'
        self.pubs = {}
        for topic, msgtype in TOPICS.items():
            if topic == 'command' and self.external:
                continue
            if topic == 'true_phase' and not self.p['publish_true_phase']:
                continue
            if topic == 'clock':
                if self.p['publish_clock']:
                    # absolute: the time source of every node listens on /clock
                    self.pubs[topic] = self.create_publisher(import_msg(msgtype), '/clock', qos)
                continue
            self.pubs[topic] = self.create_publisher(import_msg(msgtype), topic, qos)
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
        wrist_sensor(self.task)        # on before the reset's physics steps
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
        for topic, msg in self.f.state_messages(t, self.obs, wrist_wrench(self.task)):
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
            return _WAIT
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
        if action is _WAIT:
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
        self.task.scene.close()
