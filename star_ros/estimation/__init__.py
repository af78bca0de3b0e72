"""The estimator's logic without ROS: the per-step filter with its counters
(:class:`PhaseEstimator`), the diagnostics status shared by the estimator and the controller
(:mod:`.status`), and the checks of the node's surroundings in words: which clock the stamps
come from (:func:`clock_problem`), two nodes of one name (:func:`duplicate_problem`).  The
nodes (``star_ros.nodes``) are thin rclpy wrappers around these."""
from .clocks import clock_kind, clock_problem
from .duplicates import duplicate_problem
from .phase_estimator import PhaseEstimator
from .status import ERROR, OK, WARN, DiagnosticsState, Status, assembler_counts, status_of

__all__ = ['DiagnosticsState', 'ERROR', 'OK', 'PhaseEstimator', 'Status', 'WARN',
           'assembler_counts', 'clock_kind', 'clock_problem', 'duplicate_problem', 'status_of']
