"""colcon build of both packages (star_ros and the nested star_ros_interfaces) into a temp dir,
then use the result exactly as a sourced workspace would: the ament index finds the prefix, the
executables run as `ros2 run` finds them (`<prefix>/lib/star_ros/<exe>`), and the messages are
imported, with their type support libraries, from that prefix.

The underlay is the test's own environment (the venv with the ros-jazzy wheels), given to colcon
as AMENT_PREFIX_PATH/CMAKE_PREFIX_PATH, as /opt/ros/jazzy would be after `source setup.bash`.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import REPO

pytestmark = pytest.mark.slow
BIN = Path(sys.executable).parent
COLCON = BIN / 'colcon'
MESSAGES = ('PhaseEstimate', 'PhaseChange', 'StatePrediction', 'PhasePlan')


def _underlay_env(tmp):
    """The environment colcon runs in: the venv as the underlay, cmake/ninja from the venv first."""
    prefix = sys.prefix
    return dict(os.environ, COLCON_HOME=str(tmp / 'colcon_home'), COLCON_LOG_PATH=str(tmp / 'log'),
                PATH=f'{BIN}{os.pathsep}{os.environ.get("PATH", "")}',
                AMENT_PREFIX_PATH=prefix, CMAKE_PREFIX_PATH=prefix)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """A copy of the checkout as src/star_ros of a fresh workspace (the build never writes into
    the checkout)."""
    if not COLCON.exists():
        pytest.skip('colcon is not installed in this environment (pip install .[test])')
    tmp = tmp_path_factory.mktemp('colcon')
    src = tmp / 'src' / 'star_ros'
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info', 'report',
        'out', '.pytest_cache'))
    return tmp


@pytest.fixture(scope='module')
def install_base(workspace):
    # run in the package root with no --base-paths: colcon_defaults.yaml must add interfaces/
    # (what `make colcon` relies on); an explicit --base-paths would hide a broken defaults file
    root = workspace / 'src' / 'star_ros'
    cmd = [str(COLCON), 'build', '--build-base', str(workspace / 'build'),
           '--install-base', str(workspace / 'install'), '--merge-install',
           '--event-handlers', 'console_direct-',
           '--cmake-args', f'-DPython3_EXECUTABLE={sys.executable}', '-DBUILD_TESTING=OFF']
    proc = subprocess.run(cmd, env=_underlay_env(workspace), cwd=root, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert 'Finished <<< star_ros_interfaces' in proc.stdout, proc.stdout[-3000:]
    # the dependency order: messages first
    assert proc.stdout.index('Finished <<< star_ros_interfaces') < \
        proc.stdout.index('Starting >>> star_ros\n'), proc.stdout[-3000:]
    return workspace / 'install'


def _sourced_env(install_base, tmp_path):
    """What `source install/setup.bash` gives a process (for a merged install)."""
    site = next(install_base.glob('lib/python3*/site-packages'))
    env = dict(os.environ, AMENT_PREFIX_PATH=f'{install_base}{os.pathsep}{sys.prefix}',
               PYTHONPATH=str(site), ROS_HOME=str(tmp_path), ROS_LOG_DIR=str(tmp_path / 'log'),
               LD_LIBRARY_PATH=f'{install_base / "lib"}{os.pathsep}'
                               f'{os.environ.get("LD_LIBRARY_PATH", "")}')
    env.pop('PYTHONSAFEPATH', None)
    return env


def _prefix(install_base, package):
    code = ('import sys; from ament_index_python.packages import get_package_prefix, '
            'get_package_share_directory as share;'
            'print(get_package_prefix(sys.argv[1])); print(share(sys.argv[1]))')
    env = dict(os.environ, AMENT_PREFIX_PATH=f'{install_base}{os.pathsep}{sys.prefix}')
    out = subprocess.run([sys.executable, '-c', code, package], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    return Path(out[0]), Path(out[1])


def test_layout_and_help(install_base, tmp_path):
    prefix, share = _prefix(install_base, 'star_ros')
    assert prefix == install_base
    assert (share / 'package.xml').exists()
    assert (share / 'config' / 'push.yaml').exists() and (share / 'config' / 'estimator.yaml').exists()
    launch_files = sorted(p.name for p in (REPO / 'launch').glob('*.launch.py'))
    installed = sorted(p.name for p in (share / 'launch').glob('*.launch.py'))
    assert installed == launch_files
    env = _sourced_env(install_base, tmp_path)
    assert launch_files == ['controller.launch.py', 'estimator.launch.py', 'sim_demo.launch.py',
                            'two_arms.launch.py']
    for exe, needle in [('estimator', 'model_file'), ('lifecycle_estimator', 'model_file'),
                        ('trainer', '--phases'), ('recorder', 'storage'),
                        ('controller', 'control_spec'), ('sim', 'publish_clock'),
                        ('bag_repair', 'BAG')]:
        path = prefix / 'lib' / 'star_ros' / exe
        assert path.exists(), sorted(p.name for p in (prefix / 'lib' / 'star_ros').iterdir())
        # run from elsewhere, so the checkout is not what gets imported
        proc = subprocess.run([str(path), '--help'], env=env, cwd=tmp_path, capture_output=True,
                              text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert needle in proc.stdout
    code = 'import star_ros, sys; print(star_ros.__file__)'
    where = subprocess.run([sys.executable, '-c', code], env=env, cwd=tmp_path,
                           capture_output=True, text=True).stdout
    assert str(prefix) in where


# Imports every message from the prefix, round-trips one through the C type support, and names
# the files it used: the Python package and the shared libraries the process has mapped.
_FROM_PREFIX = '''
import json
import sys
import star_ros_interfaces.msg as m
from rclpy.serialization import deserialize_message, serialize_message
for name in sys.argv[1:]:
    getattr(m, name)()
msg = m.PhaseEstimate(phase_names=['free', 'contact'], posterior=[0.25, 0.75], most_likely=1)
back = deserialize_message(serialize_message(msg), m.PhaseEstimate)
assert back == msg, back
print(m.__file__)
with open('/proc/self/maps') as maps:
    print(json.dumps(sorted({line.split()[-1] for line in maps if 'libstar_ros_interfaces__' in line})))
'''


def test_messages_from_prefix(install_base, tmp_path):
    prefix, share = _prefix(install_base, 'star_ros_interfaces')
    assert prefix == install_base
    assert sorted(p.stem for p in (share / 'msg').glob('*.msg')) == sorted(MESSAGES)
    assert (share / 'msg' / 'PhaseEstimate.idl').exists()
    proc = subprocess.run([sys.executable, '-c', _FROM_PREFIX, *MESSAGES],
                          env=_sourced_env(install_base, tmp_path), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    module_file, libraries = proc.stdout.splitlines()
    assert module_file.startswith(str(install_base)), module_file
    libraries = json.loads(libraries)
    assert libraries and all(lib.startswith(str(install_base / 'lib')) for lib in libraries), \
        libraries


def _listed(workspace, *base_paths):
    cmd = [str(COLCON), 'list', '--names-only', '--base-paths', *base_paths]
    proc = subprocess.run(cmd, env=_underlay_env(workspace), cwd=workspace, capture_output=True,
                          text=True, timeout=60, check=True)
    return sorted(proc.stdout.split())


def test_workspace_needs_the_nested_base_path(workspace):
    """An apt workspace (`colcon build` in ~/ws, sources in src/): colcon's crawl stops at the
    root package, so the README's command names interfaces/ as a second base path."""
    assert _listed(workspace, 'src') == ['star_ros']
    assert _listed(workspace, 'src', 'src/star_ros/interfaces') == ['star_ros',
                                                                    'star_ros_interfaces']
