"""Shared helpers of the star_ros nodes: parameter tables, QoS, message types, the spin loop.

Parameters are declared from ONE table per node (:class:`Param` rows, in ``_params.py``): the
same table declares them in rclpy (type, default, description, read-only), prints ``--help``,
writes ``config/<node>.yaml`` (``--write-config``) and the reference tables of ``README.md``
(``--markdown``), and a test checks that the committed files match it.

The spin loop (:func:`run_node`) installs its own SIGINT/SIGTERM/SIGHUP handlers, drives the
executor with ``spin_once`` in the main thread (the only way rclpy's EventsExecutor
dispatches), drains what is already queued after a signal, then calls the node's ``close()``
(bags are closed, nothing received is lost) and shuts rclpy down.  Start-up errors (:class:`StartupError`) print
ONE line ``<node>: error: <reason>`` and exit with status 2.
"""
from __future__ import annotations

import gc
import importlib
import os
import signal
import sys
import time
from typing import Any, Callable, Sequence

from ._errors import StartupError, one_line
from ._params import Param, declare_parameters, render_help, render_markdown, render_yaml

__all__ = ['Param', 'StartupError', 'checked_phase_names', 'declare_parameters',
           'default_phase_names', 'import_msg',
           'input_qos', 'one_line', 'output_qos', 'render_markdown', 'render_yaml', 'run_node',
           'split_ros_args', 'wants_help']


def default_phase_names(n_phases: int, *candidates) -> list[str]:
    """The first candidate list that names all ``n_phases`` phases, else
    ``phase_0 .. phase_<K-1>`` (a candidate of the wrong length is passed over, not taken
    as a reason to drop the others)."""
    for c in candidates:
        if c and len(c) == n_phases:
            return [str(v) for v in c]
    return [f'phase_{i}' for i in range(n_phases)]


def checked_phase_names(n_phases: int, param, *fallbacks) -> list[str]:
    """``param`` (the node's ``phase_names`` parameter) if set, which must name exactly
    ``n_phases`` phases (StartupError otherwise), else :func:`default_phase_names` of the
    fallbacks (model metadata, task spec)."""
    if param:
        if len(param) != n_phases:
            raise StartupError(f'parameter phase_names: {len(param)} names '
                               f'({", ".join(map(str, param))}) for a model of {n_phases} phases')
        return [str(v) for v in param]
    return default_phase_names(n_phases, *fallbacks)


def wants_help(argv: Sequence[str]) -> bool:
    """``-h``/``--help`` before any ``--ros-args``."""
    for a in argv[1:]:
        if a == '--ros-args':
            return False
        if a in ('-h', '--help'):
            return True
    return False


def split_ros_args(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    """(own args, ros args incl. --ros-args ... --) of a command line."""
    own, ros, inside = [], [], False
    for a in argv:
        if a == '--ros-args':
            inside = True
            ros.append(a)
        elif inside and a == '--':
            inside = False
            ros.append(a)
        elif inside:
            ros.append(a)
        else:
            own.append(a)
    return own, ros


def import_msg(msgtype: str):
    """The rclpy class of ``pkg/msg/Type``; StartupError naming what is missing."""
    try:
        pkg, kind, name = msgtype.split('/')
    except ValueError:
        raise StartupError(f'message type {msgtype!r} is not of the form package/msg/Type') \
            from None
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
    except ImportError as exc:
        if pkg == 'star_ros':   # our own: the code is there, rosidl's generated part is not
            raise StartupError(f'the messages of star_ros (star_ros.{kind}) are not built '
                               f'(needed for {msgtype}; colcon build, or make venv: '
                               f'{one_line(exc)})') from None
        raise StartupError(f'message package {pkg} is not installed (needed for {msgtype}; '
                           f'{one_line(exc)})') from None
    try:
        cls = getattr(module, name)
    except AttributeError:
        raise StartupError(f'message type {msgtype}: package {pkg} has no {kind} {name}') \
            from None
    try:    # the C type support is loaded on first use: fail here, in one line, not there
        cls.__class__.__import_type_support__()
    except Exception as exc:
        raise StartupError(f'message package {pkg} is not installed completely: its type '
                           f'support does not load ({type(exc).__name__}: {one_line(exc)})') \
            from None
    return cls


def input_qos(depth: int, reliability: str = 'best_effort'):
    """Subscription QoS: keep last ``depth``, volatile, best effort (sensor data) or
    ``reliability='reliable'``."""
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(depth)),
                      reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=DurabilityPolicy.VOLATILE)


def output_qos(depth: int):
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, int(depth)),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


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
    except ModuleNotFoundError:     # a missing package: one line from entry_points
        raise
    except Exception as exc:  # a bug: report it in one line too, with the traceback in the log
        import traceback
        traceback.print_exc()
        print(f'{name}: error: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
    finally:
        _shut_down(name, node, old)


def node_main(name: str, summary: str, table: Sequence[Param], topics: str,
              make_node: Callable[[], Any], argv: Sequence[str] | None, intro: str) -> int:
    """``main`` of a node: --help, --write-config FILE, --markdown, else run the node."""
    argv = list(sys.argv if argv is None else argv)
    own, _ = split_ros_args(argv)
    if wants_help(argv):
        print(render_help(name, summary, table, topics))
        return 0
    if '--write-config' in own:
        i = own.index('--write-config')
        text = render_yaml(name, table, intro)
        if i + 1 < len(own):
            with open(own[i + 1], 'w') as f:
                f.write(text)
        else:
            print(text, end='')
        return 0
    if '--markdown' in own:
        print(render_markdown(table), end='')
        return 0
    extra = own[1:]
    if extra:
        print(f'{name}: error: unexpected argument(s) {" ".join(extra)} (parameters go after '
              f'--ros-args: -p NAME:=VALUE; see --help)', file=sys.stderr)
        return 2

    return run_node(name, make_node, argv, executor=lambda node: node.p['executor'])
