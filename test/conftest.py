"""Test-wide environment: DDS confined to loopback, a private domain, writable ROS_HOME.

Each test process gets its own ROS_DOMAIN_ID (set before anything imports rclpy), so
parallel runs on one machine never see each other's nodes; shared memory transport is
not isolated by network namespaces, so distinct domains are what keeps runs apart.
"""
import os
import tempfile

_ros_home = tempfile.mkdtemp(prefix='star_ros_test_roshome_')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_HOME', _ros_home)
os.environ.setdefault('ROS_LOG_DIR', os.path.join(_ros_home, 'log'))
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
