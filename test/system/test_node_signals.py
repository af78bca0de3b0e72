"""A node ends cleanly (exit 0, nothing lost) on SIGINT or SIGTERM at any moment once its main
has started: while rclpy starts and the model loads, while it spins, in the simulator's exit
linger, and a second signal while it shuts down.  Real processes, real signals.

"main has started" is read from the process itself: its handlers are installed when the
kernel shows SIGTERM caught (``SigCgt`` of /proc/PID/status; Python catches only SIGINT by
default)."""
import signal
import threading
import time
from pathlib import Path

import pytest

from ros_helpers import PY, ros_env, start, stop

pytestmark = [pytest.mark.dds, pytest.mark.skipif(not Path('/proc/self/status').exists(),
                                                  reason='needs /proc (Linux)')]


def handlers_installed(pid: int) -> bool:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('SigCgt:'):
                return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    except OSError:
        pass
    return False


class Lines:
    """stderr of a process, read in the background (the pipe must not fill up)."""

    def __init__(self, proc):
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, args=(proc.stderr,), daemon=True)
        self._t.start()

    def _read(self, f):
        for line in iter(f.readline, ''):
            self.lines.append(line)

    def wait(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(text in line for line in self.lines):
                return True
            time.sleep(0.01)
        return False

    def text(self) -> str:
        return ''.join(self.lines)


def run_and_signal(args, env, moment, sig=signal.SIGINT, timeout=90):
    """Start ``args``; send ``sig`` at ``moment`` (a function of (proc, lines) that returns
    when it is time, False if that moment never came); (rc, stderr)."""
    proc = start(args, env)
    lines = Lines(proc)
    try:
        came = moment(proc, lines)
        if proc.poll() is None:
            proc.send_signal(sig)
        proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            stop(proc, signal.SIGKILL)
    lines._t.join(timeout=5)
    return proc.returncode, came, lines.text()


def after_handlers(delay):
    def moment(proc, lines):
        end = time.monotonic() + 60
        while time.monotonic() < end and not handlers_installed(proc.pid):
            if proc.poll() is not None:
                return False
            time.sleep(0.002)
        time.sleep(delay)
        return True
    return moment


def after_line(text, delay=0.0, storm=False):
    """After ``text`` on stderr (+ ``delay``); ``storm``: then a signal every 5 ms until the
    process has ended, so that some land in every stage of its shutdown."""
    def moment(proc, lines):
        ok = lines.wait(text, 60)
        time.sleep(delay)
        end = time.monotonic() + 30
        while storm and proc.poll() is None and time.monotonic() < end:
            try:
                proc.send_signal(signal.SIGINT)
            except ProcessLookupError:
                break
            time.sleep(0.005)
        return ok
    return moment


@pytest.mark.parametrize('moment, name', [
    (after_handlers(0.0), 'as main starts'),
    (after_handlers(0.15), 'while rclpy starts / the model loads'),
    (after_line('model '), 'spinning'),
    (after_line('model ', storm=True), 'again and again while shutting down'),
])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_the_estimator_exits_0_on_a_signal_at_any_moment(tiny_model, tmp_path, moment, name, sig):
    env = ros_env(tmp_path)
    rc, came, err = run_and_signal([PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
                                    f'model_file:={tiny_model}'], env, moment, sig)
    assert came, err
    assert rc == 0, (name, rc, err[-2000:])
    assert 'Traceback' not in err, err


@pytest.mark.parametrize('when', ['linger', 'storm', 'done'])
def test_the_sim_exits_0_in_its_exit_linger_and_by_itself(tmp_path, when):
    """What failed in CI at load 5-7: SIGINT while the sim lingers after its last episode."""
    env = ros_env(tmp_path)
    args = [PY, '-m', 'star_ros.nodes.sim', '--ros-args', '-p', 'task:=push', '-p', 'episodes:=1',
            '-p', 'max_steps:=3', '-p', 'real_time_factor:=0']
    if when in ('linger', 'storm'):
        rc, came, err = run_and_signal(args, env, after_line('done: ', delay=0.3,
                                                             storm=when == 'storm'))
        assert came, err
    else:                                   # no signal: it ends by itself after the linger
        rc, came, err = run_and_signal(args, env, lambda proc, lines: proc.wait(90) is not None)
    assert rc == 0, (rc, err[-2000:])
    assert 'Traceback' not in err, err
