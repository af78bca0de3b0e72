"""``ros2 run star_ros estimator`` (and ``lifecycle_estimator``): online STAR phase estimation.

``node`` is the plain rclpy node :class:`EstimatorNode` with the parameter table and ``main``,
``lifecycle`` the managed variant (``LifecycleEstimatorNode``, imported from there: it needs
``rclpy.lifecycle``), ``core`` the rclpy body both share (parameters, topics, one filter step
per assembled step), ``model`` the model file and task spec as the estimator loads them,
``outputs`` the published messages, ``diagnostics`` the ``/diagnostics`` status.
"""
from .model import LoadedModel, load_for_estimation
from .node import INTRO, NAME, PARAMS, SUMMARY, TOPICS, EstimatorNode, main

__all__ = ['EstimatorNode', 'INTRO', 'LoadedModel', 'NAME', 'PARAMS', 'SUMMARY', 'TOPICS',
           'load_for_estimation', 'main']
