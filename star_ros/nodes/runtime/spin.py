"""The spin loop of the star_ros nodes (:func:`run_node`).

It installs its own SIGINT/SIGTERM/SIGHUP handlers, drives the executor with ``spin_once`` in
the main thread (the only way rclpy's EventsExecutor dispatches), drains what is already
queued after a signal, then calls the node's ``close()`` (bags are closed, nothing received is
lost) and shuts rclpy down.  A :class:`StartupError` while building the node prints ONE line
``<node>: error: <reason>`` and exits with status 2.
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import time
from typing import Any, Callable, Sequence

from .errors import StartupError

__all__ = ['STOP_SIGNALS', 'run_node']


def _ensure_log_dir() -> None:
    """rclpy.init fails if the log directory cannot be created: fall back to a temp dir."""
    log = os.environ.get('ROS_LOG_DIR') or os.path.join(
        os.environ.get('ROS_HOME') or os.path.expanduser('~/.ros'), 'log')
    try:
        os.makedirs(log, exist_ok=True)
        if os.access(log, os.W_OK):
            return
    except OSError:
        pass
    import tempfile
    os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='star_ros_log_')


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _install_stop_handlers() -> tuple[dict, dict]:
    """Our own SIGINT/SIGTERM/SIGHUP handlers: (``{'sig': signum or None}``, the old handlers)."""
    stop = {'sig': None}

    def on_signal(signum, _frame):
        stop['sig'] = signum

    # SIGHUP (the terminal closed) ends the node like SIGTERM: drained, closed, complete
    old = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    return stop, old


def _make_executor(node, executor: str | Callable[[Any], str]):
    """The node added to an 'events' (EventsExecutor) or 'single_threaded' executor;
    ``executor`` may be a function of the node returning one of them."""
    kind = executor(node) if callable(executor) else executor
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor()
    ex.add_node(node)
    return ex


def _spin_until_stopped(ex, node, stop: dict) -> bool:
    """Spin (and tick) until a stop signal: True; False when rclpy was shut down from outside."""
    import rclpy
    # Periodic work runs from this loop (node.tick), not from rclpy timers: a timer in
    # the EventsExecutor stalls dispatch for ~0.1 s when it fires (measured: input loss at
    # 1 kHz).  spin_once returns after every event, so tick runs at least every 0.05 s.
    # rclpy.ok() is not asked at every event (~1 us each): after an external shutdown
    # spin_once raises (ExternalShutdownException, or RCLError from single_threaded).
    tick = getattr(node, 'tick', None)
    spin_once, monotonic = ex.spin_once, time.monotonic
    try:
        while stop['sig'] is None:
            spin_once(timeout_sec=0.05)
            if tick is not None:
                tick(monotonic())
    except Exception:
        if rclpy.ok():
            raise
        return False
    return True


def _drain(ex, node) -> None:
    """Dispatch what is already queued (bounded), so nothing received is lost."""
    import rclpy
    end = time.monotonic() + 0.5
    while time.monotonic() < end and rclpy.ok():
        before = node.activity
        ex.spin_once(timeout_sec=0.02)
        if node.activity == before:
            break


def _shut_down(name: str, node, old_handlers: dict) -> None:
    """``close()`` and destroy the node (if built), shut rclpy down, restore the signal
    handlers; an error while closing is printed in one line, never raised."""
    import rclpy
    if node is not None:
        close = getattr(node, 'close', None)
        if close is not None:
            try:
                close()
            except Exception as exc:
                print(f'{name}: error while closing: {exc}', file=sys.stderr)
        try:
            node.destroy_node()
        except Exception:
            pass
    try:
        rclpy.try_shutdown()
    except Exception:
        pass
    for s, h in old_handlers.items():
        signal.signal(s, h)


def run_node(name: str, make_node: Callable[[], Any], argv: Sequence[str] | None = None,
             executor: str | Callable[[Any], str] = 'events') -> int:
    """rclpy.init, build the node, spin until SIGINT/SIGTERM/SIGHUP, drain, close, shut down.

    ``make_node()`` may raise :class:`StartupError` (one-line reason, exit 2).  ``executor``
    is 'events' (rclpy.experimental.EventsExecutor, the cheapest) or 'single_threaded', or a
    function of the node returning one of them (read from a parameter).  The node counts the
    callbacks it ran in ``activity`` (the drain stops when it stays put) and may have
    ``tick(now)`` (called from the loop with ``time.monotonic()``) and ``close()``.
    """
    argv = list(sys.argv if argv is None else argv)
    _ensure_log_dir()
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    stop, old = _install_stop_handlers()
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:
        print(f'{name}: error: rclpy.init failed ({exc})', file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = make_node()
        except StartupError as exc:
            print(f'{name}: error: {exc}', file=sys.stderr)
            return 2
        ex = _make_executor(node, executor)
        # Everything allocated so far (modules, the model, the node) is long-lived: keep the
        # cyclic GC from walking it again and again (full collections stalled the 1 kHz path).
        gc.collect()
        gc.freeze()
        if _spin_until_stopped(ex, node, stop):
            _drain(ex, node)
        return 0
    except KeyboardInterrupt:
        return 0
    except Exception as exc:  # a bug: report it in one line too, with the traceback in the log
        import traceback
        traceback.print_exc()
        print(f'{name}: error: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    finally:
        _shut_down(name, node, old)
