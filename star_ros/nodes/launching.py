"""What the launch files share beyond the node graphs: launch arguments read the way ROS
launch files read them, and the actions that make a launch behave.

* :func:`as_bool`: ``use_sim_time:=True`` / ``true`` / ``False`` / ``0`` (as nav2's launch
  files accept them); anything else is refused naming the argument.
* :func:`node_action`: a launch_ros ``Node`` (or ``LifecycleNode``) that is *required*: when it
  exits on its own the launch ends, with the reason (its last line on stderr, e.g. ``estimator:
  error: model file push.npz: no such file``) logged; with ``respawn`` a crash restarts it
  after ``respawn_delay`` s instead, except a refusal to start (exit status 2: a bad model
  file or parameter will be refused again).
  A node may instead hand over to the next of a pipeline: when it finishes (status 0) that
  one is stopped with SIGINT (sim_demo: sim, then estimator, then recorder, so the bag holds
  every estimate).
* :func:`autostart`: configure, then activate, a ``LifecycleNode`` through launch's lifecycle
  events once it runs.

launch and launch_ros are imported inside the functions: only launch files need them.
"""
from __future__ import annotations

__all__ = ['BOOL_WORDS', 'as_bool', 'autostart', 'node_action', 'respawn_arguments',
           'use_sim_time_argument']

BOOL_WORDS = {'true': True, '1': True, 'yes': True, 'on': True,
              'false': False, '0': False, 'no': False, 'off': False}
STARTUP_REFUSED = 2   # the nodes' exit status for a refused configuration (one-line reason)


def as_bool(text: str, name: str) -> bool:
    """A launch argument as a bool: true/false (any case), 1/0, yes/no, on/off."""
    try:
        return BOOL_WORDS[str(text).strip().lower()]
    except KeyError:
        raise ValueError(f'launch argument {name}: {text!r} is not a boolean '
                         f'(true or false)') from None


def use_sim_time_argument(default: str = 'false'):
    from launch.actions import DeclareLaunchArgument
    return DeclareLaunchArgument(
        'use_sim_time', default_value=default,
        description='follow the /clock topic (simulation time): true or false (True, False, '
                    '1, 0 accepted)')


def respawn_arguments():
    from launch.actions import DeclareLaunchArgument
    return [DeclareLaunchArgument('respawn', default_value='false',
                                  description='restart the node after a crash (not after a '
                                              'refused start, exit status 2): true or false'),
            DeclareLaunchArgument('respawn_delay', default_value='2.0',
                                  description='seconds before a crashed node is restarted')]


def _exit_policy(label: str, respawn: bool, last_error: dict, then: dict):
    """on_exit of a required node: end the launch with the reason, unless launch respawns it;
    a node that finished (status 0) with ``then['action']`` set stops that node instead (a
    pipeline stopped in data-flow order, each stage draining what it has)."""
    def on_exit(event, context):
        from launch.actions import EmitEvent, LogInfo, Shutdown
        rc = event.returncode
        if context.is_shutdown or (respawn and rc not in (0, STARTUP_REFUSED)):
            return None     # stopping anyway, or launch restarts it (respawn)
        if rc == 0 and then.get('action') is not None:
            import signal
            from launch.events import matches_action
            from launch.events.process import SignalProcess
            return [LogInfo(msg=f'{label} finished: stopping {then["label"]}'),
                    EmitEvent(event=SignalProcess(signal_number=signal.SIGINT,
                                                  process_matcher=matches_action(then['action'])))]
        if rc == 0:
            reason = f'{label} finished'
        else:
            why = last_error.get('line')
            reason = f'{label} exited with status {rc}' + (f': {why}' if why else '')
        return [LogInfo(msg=f'ending the launch: {reason}'), Shutdown(reason=reason)]
    return on_exit


def node_action(*, executable: str, name: str, namespace: str, parameters: list,
                respawn: bool = False, respawn_delay: float = 2.0, managed: bool = False,
                label: str | None = None, then: dict | None = None) -> list:
    """[the Node or LifecycleNode action, the handler that keeps its last stderr line].
    ``then``: ``{'action': node action, 'label': its name}`` to stop when this one finishes
    (filled in by the caller, possibly after this call)."""
    from launch.actions import RegisterEventHandler
    from launch.event_handlers import OnProcessIO
    from launch_ros.actions import LifecycleNode, Node
    label = label or '/'.join(p for p in (namespace.strip('/'), name) if p)
    last_error: dict = {}
    kind = LifecycleNode if managed else Node
    action = kind(package='star_ros', executable=executable, name=name,
                  namespace=namespace, output='screen', parameters=parameters,
                  respawn=respawn, respawn_delay=respawn_delay,
                  on_exit=_exit_policy(label, respawn, last_error,
                                       then if then is not None else {}))

    def keep_last_line(event):
        lines = [ln for ln in event.text.decode(errors='replace').splitlines() if ln.strip()]
        if lines:
            last_error['line'] = lines[-1].strip()
    return [action, RegisterEventHandler(OnProcessIO(target_action=action,
                                                      on_stderr=keep_last_line))]


def autostart(node) -> list:
    """Configure ``node`` (a LifecycleNode action) once its process runs, and activate it once
    configured, through launch's lifecycle events (what launch_ros does for autostart)."""
    import lifecycle_msgs.msg
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessStart
    from launch.events import matches_action
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState
    T = lifecycle_msgs.msg.Transition

    def change(transition):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition))
    return [RegisterEventHandler(OnProcessStart(
                target_action=node, on_start=[change(T.TRANSITION_CONFIGURE)])),
            RegisterEventHandler(OnStateTransition(
                target_lifecycle_node=node, start_state='configuring', goal_state='inactive',
                entities=[change(T.TRANSITION_ACTIVATE)]))]
