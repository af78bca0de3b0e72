"""The Fetch arm of gymnasium-robotics (MuJoCo): scripted pushes recorded into rosbag2 bags
(``python -m star_ros.robots.fetch --help``).  Needs the ``robots`` extra; no rclpy."""
