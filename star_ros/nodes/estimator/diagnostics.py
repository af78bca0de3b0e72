"""The estimator's diagnostics status (kept for existing imports): the builder is
:mod:`star_ros.estimation.status`, without ROS, shared with the controller."""
from __future__ import annotations

from star_ros.estimation.status import (ERROR, OK, STALL_PERIODS, WARN, DiagnosticsState,
                                        Status, assembler_counts, latency_values, status_of)

__all__ = ['ERROR', 'OK', 'STALL_PERIODS', 'WARN', 'DiagnosticsState', 'Status',
           'assembler_counts', 'latency_values', 'status_of']
