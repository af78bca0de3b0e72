"""``ros2 run star_ros recorder``: record topics to a rosbag2 bag (sqlite3 or mcap), durably.

For machines without ``ros2 bag``.  Raw subscriptions deliver the exact CDR bytes, which are
written through ``star_ros.bags.BagWriter``: ``metadata.yaml`` plus sqlite3/mcap storage,
topics under their resolved absolute names, the publishers' offered QoS profiles, type
hashes.  Any type whose ``.msg`` is installed (ament index) can be recorded.  A topic is
subscribed when its first publisher appears, with the publishers' reliability and
durability under ``qos_reliability: auto`` (as ``ros2 bag record`` does).  The log time of a
message is its receive time on the node clock (sim time under ``use_sim_time``).
SIGINT/SIGTERM/SIGHUP: what is queued is drained and written, then the bag is closed.
SIGKILL: at most the last ``flush_period`` of messages is lost; ``ros2 run star_ros
bag_repair BAG`` then completes the bag.

    ros2 run star_ros recorder --ros-args -p topics:=[joint_states,command] -p output:=bag1
    ros2 run star_ros recorder --ros-args -p task_spec:=config/push.yaml -p storage:=mcap
"""
from __future__ import annotations

import sys
import time

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from .runtime import Param, StartupError, declare_parameters, import_msg, node_main

NAME = 'recorder'

PARAMS = (
    Param('topics', 'string_array', [],
          'Topics to record, relative names (resolved in the node namespace). Each entry is NAME '
          'or NAME=pkg/msg/Type (NAME:pkg/msg/Type only inside quotes, e.g. '
          '"[\'a:std_msgs/msg/Int32\']", since rcl parses the value as YAML); without a type '
          'the type is taken from the ROS graph once a publisher appears.'),
    Param('task_spec', 'string', '',
          'Task spec YAML (a path, or a shipped spec by name: push, mill): also record its '
          'input topics and its label topic, with their types.'),
    Param('output', 'string', '',
          'Bag directory to create (must not exist); empty: star_ros_bag_<YYYYmmdd_HHMMSS>.'),
    Param('storage', 'string', 'sqlite3', 'rosbag2 storage plugin.', choices=('sqlite3', 'mcap')),
    Param('qos_reliability', 'string', 'auto',
          'Subscription reliability; auto: decided when the first publisher of the topic '
          'appears, reliable (and transient local) if every publisher offers it, else best '
          'effort (like ros2 bag record). reliable or best_effort: a topic whose type is known '
          '(NAME=Type, or from task_spec) is subscribed at start, before any publisher appears '
          '(volatile; the offered QoS stored for it lists the publishers seen then).',
          choices=('auto', 'reliable', 'best_effort')),
    Param('qos_depth', 'int', 1000, 'Subscription queue depth.', 'messages'),
    Param('discovery_period', 'double', 0.5,
          'How often the graph is polled for publishers of topics not subscribed yet.', 's'),
    Param('flush_period', 'double', 0.1,
          'Received messages are committed (sqlite3) or written as a chunk (mcap) at least this '
          'often: the most a SIGKILL of the recorder can lose.', 's'),
    Param('executor', 'string', 'events', 'rclpy executor driving the node.',
          choices=('events', 'single_threaded')),
)

SUMMARY = __doc__.split('\n\n')[1]
TOPICS = 'Topics: subscribes to the configured ones (raw); publishes nothing.'
INTRO = 'Parameters of `ros2 run star_ros recorder` (README.md).'


def subscription_qos(offered, depth: int, reliability: str):
    """The subscription QoS for publishers offering ``offered`` (rclpy QoSProfiles):
    ``reliability`` 'auto' takes reliable / transient local only if every publisher offers it."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if reliability == 'auto':
        reliable = bool(offered) and all(
            q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    else:
        reliable = reliability == 'reliable'
    latched = bool(offered) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(depth)),
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL
                                  if latched and reliability == 'auto'
                                  else DurabilityPolicy.VOLATILE))


class RecorderNode(Node):
    """Records the configured topics into a bag created in the constructor.

    ``RecorderNode('rec', parameter_overrides=[Parameter('topics', value=['a'])])`` builds one
    in a process of your own; call :meth:`tick` from the spin loop (``run_node`` does) so
    discovery and flushes happen while no message arrives, and :meth:`close` at the end."""

    def __init__(self, node_name: str = NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        from star_ros import bags
        from star_ros.taskspec import TaskSpecError, load_task_spec
        self.p = declare_parameters(self, PARAMS)
        self.activity = 0
        wanted: dict[str, str | None] = {}
        for entry in self.p['topics']:
            name, _, mt = entry.replace(':', '=', 1).partition('=')
            if not name:
                raise StartupError(f'parameter topics: empty entry in {self.p["topics"]!r}')
            wanted[name] = mt or None
        if self.p['task_spec']:
            try:
                spec = load_task_spec(self.p['task_spec'])
            except TaskSpecError as exc:
                raise StartupError(str(exc)) from None
            for t, mt in spec.all_topics().items():
                wanted.setdefault(t, mt)
        if not wanted:
            raise StartupError('nothing to record: set -p topics:=[NAME,...] or -p task_spec:=FILE')
        out = self.p['output'] or time.strftime('star_ros_bag_%Y%m%d_%H%M%S')
        self.resolved = {t: self.resolve_topic_name(t) for t in wanted}
        for t, mt in wanted.items():
            if mt is not None:
                self._check_type(t, mt)
        try:
            self.bag = bags.BagWriter(out, storage=self.p['storage'],
                                       flush_period=self.p['flush_period'])
        except bags.BagError as exc:
            raise StartupError(str(exc)) from None
        self.output = out
        self.subs = {}
        self.incompatible: dict[str, int] = {}   # topic -> publishers whose QoS did not match
        self.unrecordable: dict[str, str] = {}   # topic -> why its discovered type cannot be
        self.pending = dict(wanted)          # topic -> type (None: not known yet)
        self._next_discovery = 0.0
        self.tick(time.monotonic())
        self.get_logger().info(f'recording {", ".join(self.resolved.values())} to {out} '
                               f'({self.p["storage"]}, flushed every '
                               f'{self.p["flush_period"]:g} s)')

    def _check_type(self, topic, mt):
        from star_ros import bags
        problems = bags.ensure_types(mt)
        if mt not in bags.typestore().fielddefs:
            raise StartupError(f'topic {topic}: unknown message type {mt} ('
                               + ('; '.join(problems) or 'no .msg definition installed under '
                                  'the ament index') + ')')
        import_msg(mt)

    def tick(self, now):
        """Called by the spin loop with ``time.monotonic()``: flush the bag when due, and
        poll the graph for the publishers of topics not subscribed yet."""
        self.bag.tick(now)
        if self.pending and now >= self._next_discovery:
            self._next_discovery = now + float(self.p['discovery_period'])
            self._discover()

    def _discover(self):
        types = None
        for t, mt in list(self.pending.items()):
            resolved = self.resolved[t]
            if mt is None:
                if types is None:
                    types = dict(self.get_topic_names_and_types())
                mts = types.get(resolved)
                if not mts:
                    continue
                if len(mts) > 1:
                    self.get_logger().warning(f'{resolved}: several types {mts}; recording {mts[0]}')
                mt = mts[0]
                try:
                    self._check_type(t, mt)
                except StartupError as exc:
                    self.get_logger().error(f'{resolved}: not recorded: {exc}')
                    self.unrecordable[resolved] = str(exc)
                    del self.pending[t]
                    continue
                self.pending[t] = mt
            infos = self.get_publishers_info_by_topic(resolved)
            if not infos and self.p['qos_reliability'] == 'auto':
                continue                      # decided when a publisher appears
            # a set reliability and a known type: subscribed at once, so nothing published
            # after the recorder started waits on its discovery poll
            self._subscribe(t, mt, [i.qos_profile for i in infos])

    def _subscribe(self, t, mt, offered):
        from star_ros import bags
        resolved = self.resolved[t]
        qos = subscription_qos(offered, self.p['qos_depth'], self.p['qos_reliability'])
        self.bag.add_topic(resolved, mt, [bags.qos_from_rclpy(q) for q in offered])
        self.subs[t] = self.create_subscription(
            import_msg(mt), t, self._callback(resolved), qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(
                incompatible_qos=self._on_incompatible(resolved, qos)))
        del self.pending[t]
        self.get_logger().info(f'{resolved} [{mt}]: {len(offered)} publisher(s), subscribed '
                               f'{qos.reliability.name.lower()}/{qos.durability.name.lower()}')

    def _on_incompatible(self, resolved, qos):
        def cb(info):
            # a publisher that appeared later with a QoS our subscription cannot match: DDS
            # delivers nothing from it, so say so (and count it) instead of losing it quietly
            self.incompatible[resolved] = info.total_count
            self.get_logger().warning(
                f'{resolved}: {info.total_count} publisher(s) offer a QoS incompatible with the '
                f'{qos.reliability.name.lower()}/{qos.durability.name.lower()} subscription '
                f'(policy {info.last_policy_kind}); their messages are not recorded '
                f'(qos_reliability:=best_effort matches every publisher)')
        return cb

    def _callback(self, resolved):
        write = self.bag.write_raw
        clock = self.get_clock()

        def cb(data):
            ns = clock.now().nanoseconds or time.time_ns()
            write(resolved, ns, data)
            self.activity += 1
        return cb

    def close(self):
        self.bag.close()
        n = sum(self.bag.counts.values())
        print(f'{NAME}: wrote {n} messages on {len(self.bag.counts)} topic(s) to '
              f'{self.output} ({", ".join(f"{t}: {c}" for t, c in sorted(self.bag.counts.items()))})',
              file=sys.stderr)
        if self.pending:
            print(f'{NAME}: never saw a publisher on {", ".join(self.pending)}', file=sys.stderr)
        for topic, why in sorted(self.unrecordable.items()):
            print(f'{NAME}: {topic} not recorded: {why}', file=sys.stderr)
        for topic, n in sorted(self.incompatible.items()):
            print(f'{NAME}: {topic}: {n} publisher(s) with incompatible QoS were not recorded',
                  file=sys.stderr)


def main(argv=None) -> int:
    return node_main(NAME, SUMMARY, PARAMS, TOPICS, RecorderNode, argv, INTRO)


if __name__ == '__main__':
    sys.exit(main())
