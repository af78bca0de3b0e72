"""star_ros: STAR phase models of manipulation tasks for ROS 2.

Sub-packages:
  model   pure numpy/scipy model, inference and EM (never imports rclpy)
  sim     pybullet simulation of the two-arm, five-finger robot (no rclpy)
  nodes   thin rclpy wrappers: estimator, trainer, recorder, sim bridge
  demo    the end-to-end reproduction of the paper's experiments
"""
__version__ = '0.1.0'
