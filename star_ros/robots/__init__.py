"""Robots written by others, recorded into rosbag2 bags for star_ros (no rclpy here)."""
