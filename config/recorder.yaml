# Parameters of `ros2 run star_ros recorder` (README.md).
#
# Generated from the parameter table of star_ros.nodes.recorder:
#   python -m star_ros.nodes.recorder --write-config config/recorder.yaml
# `/**` applies to the node under any name or namespace.
/**:
  ros__parameters:
    # Topics to record, relative names (resolved in the node namespace). Each entry is NAME or NAME=pkg/msg/Type (NAME:pkg/msg/Type only inside quotes, e.g. "['a:std_msgs/msg/Int32']", since rcl parses the value as YAML); without a type the type is taken from the ROS graph once a publisher appears. (string_array; read-only)
    topics: []
    # Task spec YAML (a path, or a shipped spec by name: push, mill): also record its input topics and its label topic, with their types. (string; read-only)
    task_spec: ''
    # Bag directory to create (must not exist); empty: star_ros_bag_<YYYYmmdd_HHMMSS>. (string; read-only)
    output: ''
    # rosbag2 storage plugin. (string; one of sqlite3 | mcap; read-only)
    storage: sqlite3
    # Subscription reliability; auto: decided when the first publisher of the topic appears, reliable (and transient local) if every publisher offers it, else best effort (like ros2 bag record). reliable or best_effort: a topic whose type is known (NAME=Type, or from task_spec) is subscribed at start, before any publisher appears (volatile; the offered QoS stored for it lists the publishers seen then). (string; one of auto | reliable | best_effort; read-only)
    qos_reliability: auto
    # Subscription queue depth. (int; messages; read-only)
    qos_depth: 1000
    # How often the graph is polled for publishers of topics not subscribed yet. (double; s; read-only)
    discovery_period: 0.5
    # Received messages are committed (sqlite3) or written as a chunk (mcap) at least this often: the most a SIGKILL of the recorder can lose. (double; s; read-only)
    flush_period: 0.1
    # rclpy executor driving the node. (string; one of events | single_threaded; read-only)
    executor: events
