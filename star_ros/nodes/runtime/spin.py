"""The spin loop of the star_ros nodes (:func:`run_node`).

It drives the executor with ``spin_once`` in the main thread (the only way rclpy's
EventsExecutor dispatches), drains what is already queued after a signal, then calls the
node's ``close()`` (bags are closed, nothing received is lost) and shuts rclpy down.  A
:class:`StartupError` while building the node prints ONE line ``<node>: error: <reason>`` and
exits with status 2.

Signals: ``node_main`` installs the SIGINT/SIGTERM/SIGHUP handlers first thing
(:func:`install_stop_handlers`) and keeps them until the process ends, so a signal at any
moment from then on -- while rclpy starts, the model loads, during the spin, a node's exit
linger, the drain, ``close()`` or rclpy's shutdown -- ends the node the same way: drained,
closed, exit 0.  A node that ends by itself (the simulator after its episodes) says so with
``finished()``; it is never ended by an exception from a callback.  Once it has ended, the
signals are ignored (Python's finalization would otherwise restore their default action
while DDS tears down).  Only a signal that arrives while Python is still importing the
node's modules, before ``main`` runs (nothing has been received yet), gets the signal's
default action (killed by it: status -2 / -15 as Python reports it).
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import time
from typing import Any, Callable, Sequence

from .errors import StartupError

__all__ = ['STOP_SIGNALS', 'install_stop_handlers', 'run_node']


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


def install_stop_handlers() -> tuple[dict, dict]:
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
    finished = getattr(node, 'finished', None)     # a node that ends by itself (the sim)
    spin_once, monotonic = ex.spin_once, time.monotonic
    try:
        while stop['sig'] is None and getattr(node, 'exit_status', None) is None:
            spin_once(timeout_sec=0.05)
            if tick is not None:
                tick(monotonic())
            if finished is not None and finished():
                break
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
             executor: str | Callable[[Any], str] = 'events', stop: dict | None = None) -> int:
    """rclpy.init, build the node, spin until SIGINT/SIGTERM/SIGHUP, drain, close, shut down.

    ``make_node()`` may raise :class:`StartupError` (one-line reason, exit 2).  ``executor``
    is 'events' (rclpy.experimental.EventsExecutor, the cheapest) or 'single_threaded', or a
    function of the node returning one of them (read from a parameter).  The node counts the
    callbacks it ran in ``activity`` (the drain stops when it stays put) and may have
    ``tick(now)`` (called from the loop with ``time.monotonic()``), ``finished()`` (True:
    it is done, end as after a signal) and ``close()``.  A node that sets ``exit_status``
    (an int) stops the loop: it is closed and the process exits with that status (the
    recorder on a full disk).  ``stop``: the state of handlers
    installed already (:func:`install_stop_handlers`, kept to the end of the process);
    None installs them here and restores the previous ones on return (in-process use).
    """
    argv = list(sys.argv if argv is None else argv)
    old: dict = {}
    if stop is None:
        stop, old = install_stop_handlers()
    _ensure_log_dir()
    import rclpy
    from rclpy.signals import SignalHandlerOptions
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
        if _spin_until_stopped(ex, node, stop) and getattr(node, 'exit_status', None) is None:
            _drain(ex, node)
        return getattr(node, 'exit_status', None) or 0
    except KeyboardInterrupt:
        return 0
    except ModuleNotFoundError:     # a missing package: one line from star_ros.entry_points
        raise
    except Exception as exc:  # a bug: report it in one line too, with the traceback in the log
        import traceback
        traceback.print_exc()
        print(f'{name}: error: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    finally:
        _shut_down(name, node, old)
