"""colcon build into a temp dir, then run the executables exactly as `ros2 run` finds them:
prefix from the ament index (AMENT_PREFIX_PATH = the install base), `<prefix>/lib/star_ros/<exe>`.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import REPO

pytestmark = pytest.mark.slow
COLCON = Path(sys.executable).with_name('colcon')


@pytest.fixture(scope='module')
def install_base(tmp_path_factory):
    if not COLCON.exists():
        pytest.skip('colcon is not installed in this environment (pip install .[test])')
    tmp = tmp_path_factory.mktemp('colcon')
    # build from a copy of the sources so that the build never writes into the checkout
    src = tmp / 'src' / 'star_ros'
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info', 'report',
        'out', '.pytest_cache'))
    env = dict(os.environ, COLCON_HOME=str(tmp / 'colcon_home'), COLCON_LOG_PATH=str(tmp / 'log'))
    cmd = [str(COLCON), 'build', '--base-paths', str(tmp / 'src'),
           '--build-base', str(tmp / 'build'), '--install-base', str(tmp / 'install'),
           '--merge-install', '--event-handlers', 'console_direct-']
    proc = subprocess.run(cmd, env=env, cwd=tmp, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return tmp / 'install'


def _prefix(install_base):
    code = ('from ament_index_python.packages import get_package_prefix, get_package_share_directory;'
            'print(get_package_prefix("star_ros")); print(get_package_share_directory("star_ros"))')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install_base))
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    return Path(out[0]), Path(out[1])


def test_layout_and_help(install_base, tmp_path):
    prefix, share = _prefix(install_base)
    assert prefix == install_base
    assert (share / 'package.xml').exists()
    assert (share / 'config' / 'push.yaml').exists() and (share / 'config' / 'estimator.yaml').exists()
    site = next(prefix.glob('lib/python3*/site-packages'))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install_base),
               PYTHONPATH=str(site), ROS_HOME=str(tmp_path), ROS_LOG_DIR=str(tmp_path / 'log'))
    env.pop('PYTHONSAFEPATH', None)
    for exe, needle in [('estimator', 'model_file'), ('trainer', '--phases'),
                        ('recorder', 'storage')]:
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
