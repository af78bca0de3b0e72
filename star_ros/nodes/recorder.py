"""``ros2 run star_ros recorder``: record topics to a rosbag2 bag (sqlite3 or mcap).

For machines without ``ros2 bag``.  Raw subscriptions deliver the exact CDR bytes, which are
written through ``star_ros.bagio.BagWriter`` (rosbags), so the bag is what ``ros2 bag record``
writes: ``metadata.yaml`` plus sqlite3/mcap storage, topics under their resolved absolute names,
Jazzy type hashes.  The log time of a message is its receive time on the node clock (sim time
under ``use_sim_time`` once ``/clock`` runs).  SIGINT/SIGTERM: what is already queued is
drained and written, then the bag is closed; nothing received is lost.

    ros2 run star_ros recorder --ros-args -p topics:=[joint_states,command] -p output:=bag1
    ros2 run star_ros recorder --ros-args -p task_spec:=config/push.yaml -p storage:=mcap
"""
from __future__ import annotations

import sys
import time

from ._common import Param, StartupError, declare_parameters, node_main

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
          'Subscription reliability; auto: reliable if every publisher offers reliable, '
          'else best effort (like ros2 bag record).', choices=('auto', 'reliable', 'best_effort')),
    Param('qos_depth', 'int', 1000, 'Subscription queue depth.', 'messages'),
    Param('discovery_period', 'double', 0.5,
          'How often the graph is polled for topics whose type is not known yet.', 's'),
    Param('executor', 'string', 'events', 'rclpy executor driving the node.',
          choices=('events', 'single_threaded')),
)

SUMMARY = __doc__.split('\n\n')[1]
TOPICS = 'Topics: subscribes to the configured ones (raw); publishes nothing.'


def make_node():
    from rclpy.node import Node
    from rclpy.qos import ReliabilityPolicy

    from star_ros import bagio
    from star_ros.taskspec import TaskSpecError, load_task_spec
    from ._common import import_msg, input_qos

    class RecorderNode(Node):
        def __init__(self):
            super().__init__(NAME)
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
                self.bag = bagio.BagWriter(out, storage=self.p['storage'])
            except bagio.BagError as exc:
                raise StartupError(str(exc)) from None
            self.output = out
            self.subs = {}
            self.pending = dict(wanted)
            self._subscribe_known()
            self._next_discovery = 0.0
            self.get_logger().info(f'recording {", ".join(self.resolved.values())} to {out} '
                                   f'({self.p["storage"]})')

        def _check_type(self, topic, mt):
            if mt not in bagio.typestore().fielddefs:
                raise StartupError(f'topic {topic}: unknown message type {mt}')
            import_msg(mt)

        def _qos(self, resolved):
            rel = self.p['qos_reliability']
            if rel == 'auto':
                infos = self.get_publishers_info_by_topic(resolved)
                rel = 'reliable' if infos and all(
                    i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos) \
                    else 'best_effort'
            return input_qos(self.p['qos_depth'], rel)

        def _subscribe_known(self):
            for t, mt in list(self.pending.items()):
                if mt is None:
                    continue
                resolved = self.resolved[t]
                self.bag.add_topic(resolved, mt)
                cls = import_msg(mt)
                self.subs[t] = self.create_subscription(
                    cls, t, self._callback(resolved), self._qos(resolved), raw=True)
                del self.pending[t]

        def tick(self, now):
            """Called by the spin loop (run_node): poll the graph for untyped topics."""
            if self.pending and now >= self._next_discovery:
                self._next_discovery = now + float(self.p['discovery_period'])
                self._discover()

        def _discover(self):
            types = dict(self.get_topic_names_and_types())
            for t in list(self.pending):
                mts = types.get(self.resolved[t])
                if mts:
                    mt = mts[0]
                    try:
                        self._check_type(t, mt)
                    except StartupError as exc:
                        self.get_logger().error(str(exc))
                        del self.pending[t]
                        continue
                    self.pending[t] = mt
                    self.get_logger().info(f'{self.resolved[t]}: {mt}')
            self._subscribe_known()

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

    return RecorderNode()


def main(argv=None) -> int:
    return node_main(NAME, SUMMARY, PARAMS, TOPICS, make_node, argv,
                     'Parameters of `ros2 run star_ros recorder` (README.md).')


if __name__ == '__main__':
    sys.exit(main())
