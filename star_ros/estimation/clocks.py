"""Which clock stamps come from, against the node's own clock: ``use_sim_time`` mistakes in
words.  No rclpy.

A stamp is *epoch time* (a wall clock) if it lies after 2001-09-09 (1e18 ns), else it is
*sim time* (or another clock counted from its start: a simulator's, a bag's).  An estimator
without ``use_sim_time`` fed sim-time stamps sees stamp ages of decades; one with it fed
wall-clock stamps sees stamps decades in the future.  Both run (the filter needs only the
stamps' differences), so the mismatch is a WARN with its likely fix, not a refusal.
"""
from __future__ import annotations

__all__ = ['EPOCH_NS', 'clock_kind', 'clock_problem']

EPOCH_NS = 10 ** 18          # 2001-09-09T01:46:40Z: stamps later than this are wall clock
SAME_CLOCK_NS = 3600 * 10 ** 9   # stamps farther than this from the node clock: a hint


def clock_kind(ns: int) -> str:
    """'wall' (epoch time) or 'sim' (a clock counted from its start)."""
    return 'wall' if ns >= EPOCH_NS else 'sim'


def clock_problem(stamp_ns: int, now_ns: int, use_sim_time: bool) -> str:
    """'' if the last step's stamp and the node clock agree, else the mismatch in words with
    the likely fix.  ``now_ns``: the node clock (sim time under ``use_sim_time``, 0 before
    the first /clock message)."""
    if not stamp_ns:
        return ''
    if use_sim_time and now_ns == 0:
        return ('use_sim_time is true but no /clock has been received (the stamps are '
                f'{clock_kind(stamp_ns)} time): is a simulator or `ros2 bag play --clock` '
                'publishing /clock?')
    stamps, node = clock_kind(stamp_ns), clock_kind(now_ns)
    if stamps == 'sim' and node == 'wall':
        return (f'the stamps are sim time ({stamp_ns / 1e9:.3f} s) but the node clock is wall '
                'time: use_sim_time:=true likely needed')
    if stamps == 'wall' and node == 'sim':
        return (f'the stamps are wall-clock time but the node runs on sim time '
                f'({now_ns / 1e9:.3f} s, use_sim_time true): use_sim_time:=false likely '
                'needed, or the publishers stamp with the wall clock instead of sim time')
    if abs(now_ns - stamp_ns) > SAME_CLOCK_NS:
        return (f'the stamps are {(now_ns - stamp_ns) / 1e9:+.0f} s from the node clock '
                '(another clock, or a bag played without --clock?)')
    return ''
