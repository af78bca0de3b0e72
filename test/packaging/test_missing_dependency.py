"""A Python package missing at run time ends every executable with ONE line naming the
package and how to install it (pip and rosdep), exit status 2: the executables as setup.py
(and CMakeLists.txt's launchers) run them, with the package made unimportable by a
sitecustomize shim (test/fixtures/hide_modules)."""
from __future__ import annotations

import re
import subprocess

import pytest

from ros_helpers import PY, REPO, hide_modules, ros_env

LINE = '{exe}: error: Python package {module} is not installed (pip install {pip}; rosdep key {key})'


def _console_scripts() -> dict[str, str]:
    text = (REPO / 'setup.py').read_text()
    return dict(re.findall(r"'(\w+) = (star_ros[\w.]*:\w+)'", text))


def _cases(tiny_model, push_model, tiny_data, tmp_path):
    """exe -> (hidden module, pip name, rosdep key, arguments that reach its use)."""
    fake = tmp_path / 'fake_bag'
    fake.mkdir()
    (fake / 'fake_bag_0.mcap').write_bytes(b'')
    return {
        'estimator': ('numba', 'numba', 'python3-numba',
                      ['--ros-args', '-p', f'model_file:={tiny_model}']),
        'lifecycle_estimator': ('numba', 'numba', 'python3-numba',
                                ['--ros-args', '-p', f'model_file:={tiny_model}']),
        'trainer': ('numba', 'numba', 'python3-numba',
                    [str(tiny_data['bag']), '--task', str(tiny_data['spec']), '--phases', '2',
                     '--out', str(tmp_path / 'm.npz')]),
        'evaluate': ('numba', 'numba', 'python3-numba',
                     ['--model', str(tiny_model), '--bags', str(tiny_data['bag'])]),
        'recorder': ('rosbags', 'rosbags', 'python3-rosbags-pip',
                     ['--ros-args', '-p', 'task_spec:=push', '-p', f'output:={tmp_path / "rec"}']),
        'sim': ('pybullet', 'pybullet', 'python3-pybullet-pip', ['--ros-args']),
        'controller': ('numba', 'numba', 'python3-numba',
                       ['--ros-args', '-p', f'model_file:={push_model}']),
        'bag_repair': ('rosbags', 'rosbags', 'python3-rosbags-pip', [str(fake)]),
    }


def test_every_executable_is_covered():
    assert sorted(_console_scripts()) == sorted(
        ['estimator', 'lifecycle_estimator', 'trainer', 'evaluate', 'recorder', 'sim',
         'controller', 'bag_repair'])


@pytest.mark.parametrize('exe', ['estimator', 'lifecycle_estimator', 'trainer', 'evaluate',
                                 'recorder', 'sim', 'controller', 'bag_repair'])
def test_missing_package_is_one_line(exe, tiny_model, push_model, tiny_data, tmp_path):
    module, pip, key, args = _cases(tiny_model, push_model, tiny_data, tmp_path)[exe]
    target, func = _console_scripts()[exe].split(':')
    code = f'import sys; from {target} import {func}; sys.exit({func}())'
    env = hide_modules(ros_env(tmp_path), module)
    proc = subprocess.run([PY, '-c', code, *args], env=env, capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert lines == [LINE.format(exe=exe, module=module, pip=pip, key=key)], proc.stderr[-2000:]


def test_the_shim_hides_only_what_it_names(tmp_path):
    env = hide_modules(ros_env(tmp_path), 'numba')
    code = 'import yaml\ntry:\n    import numba.core\nexcept ModuleNotFoundError as e:\n    print(e.name)'
    out = subprocess.run([PY, '-c', code], env=env, capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ['numba'], out.stderr     # the parent is imported first
