"""A :class:`~star_ros.estimation.status.Status` as ``diagnostic_msgs`` (the one place the
nodes build DiagnosticArray messages)."""
from __future__ import annotations

from star_ros.estimation.status import Status

__all__ = ['diagnostic_array']


def diagnostic_array(statuses: list[Status], stamp):
    """A ``diagnostic_msgs/DiagnosticArray`` of ``statuses``, stamped ``stamp`` (a
    builtin_interfaces/Time: the node clock)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray(status=[
        DiagnosticStatus(level=bytes([s.level]), name=s.name, message=s.message,
                         hardware_id=s.hardware_id,
                         values=[KeyValue(key=str(k), value=str(v)) for k, v in s.values.items()])
        for s in statuses])
    arr.header.stamp = stamp
    return arr
