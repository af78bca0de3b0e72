"""Every dependency key of every package.xml resolves in ros/rosdistro, as `rosdep install
--from-paths src --ignore-src` resolves it on Ubuntu Noble for Jazzy.

Needs a ros/rosdistro checkout, named the way rosdep itself is pointed at one:
ROSDISTRO_INDEX_URL=file://<checkout>/index-v4.yaml (skipped otherwise; no network is used).
A key resolves if it is a package released into jazzy/distribution.yaml or a key of the
rosdep/*.yaml files with a rule for ubuntu noble (apt or pip).  The second test runs the real
`rosdep` (keys, update from a local sources list, resolve) when it is installed.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ros_helpers import REPO

DISTRO, OS_NAME, OS_VERSION = 'jazzy', 'ubuntu', 'noble'
SKIP_DIRS = {'.venv', '.git', 'build', 'install', 'log', '__pycache__', 'report', 'out'}


def _checkout() -> Path:
    url = os.environ.get('ROSDISTRO_INDEX_URL', '')
    if not url.startswith('file://'):
        pytest.skip('no ros/rosdistro checkout: set ROSDISTRO_INDEX_URL=file://<checkout>/'
                    'index-v4.yaml (git clone https://github.com/ros/rosdistro)')
    root = Path(url[len('file://'):]).parent
    if not (root / 'rosdep' / 'base.yaml').exists():
        pytest.skip(f'{root}: not a ros/rosdistro checkout (no rosdep/base.yaml)')
    return root


def _manifests():
    from catkin_pkg.package import parse_package
    found = []
    for path in REPO.rglob('package.xml'):
        if not SKIP_DIRS & set(path.relative_to(REPO).parts):
            pkg = parse_package(str(path))
            pkg.evaluate_conditions({'ROS_VERSION': '2', 'ROS_DISTRO': DISTRO,
                                     'ROS_PYTHON_VERSION': '3'})
            found.append(pkg)
    return found


def _keys(packages) -> dict[str, set[str]]:
    """{key: packages naming it} over every kind of dependency, without our own packages."""
    own = {p.name for p in packages}
    keys: dict[str, set[str]] = {}
    for p in packages:
        deps = (p.build_depends + p.buildtool_depends + p.build_export_depends +
                p.buildtool_export_depends + p.exec_depends + p.test_depends + p.doc_depends)
        for d in deps:
            if d.evaluated_condition is not False and d.name not in own:
                keys.setdefault(d.name, set()).add(p.name)
    return keys


def _released(root: Path) -> set[str]:
    dist = yaml.safe_load((root / DISTRO / 'distribution.yaml').read_text())
    names = set()
    for repo_name, repo in dist['repositories'].items():
        release = repo.get('release')
        if release:
            names.update(release.get('packages', [repo_name]))
    return names


def _noble_rule(rule) -> bool:
    """Whether a rosdep rule has a resolution for ubuntu noble."""
    rule = (rule or {}).get(OS_NAME)
    if isinstance(rule, dict) and any(k in rule for k in ('apt', 'pip', 'source')):
        return True
    if isinstance(rule, dict):                  # per version: noble or the wildcard
        rule = rule.get(OS_VERSION, rule.get('*'))
    return bool(rule)


def _rosdep_rules(root: Path) -> dict:
    rules = {}
    for name in ('base.yaml', 'python.yaml', 'ruby.yaml'):
        rules.update(yaml.safe_load((root / 'rosdep' / name).read_text()))
    return rules


def _unresolved(keys, released, rules):
    return sorted(k for k in keys if k not in released and not _noble_rule(rules.get(k)))


def test_every_key_is_in_rosdistro():
    root = _checkout()
    packages = _manifests()
    keys = _keys(packages)
    assert keys, 'no dependency keys read'
    released, rules = _released(root), _rosdep_rules(root)
    missing = _unresolved(keys, released, rules)
    assert not missing, [f'{k} (in {", ".join(sorted(keys[k]))})' for k in missing]
    # the check can fail: a key that is not there is reported
    assert _unresolved(['python3-no-such-module-for-star-ros'], released, rules)


def _rosdep():
    for candidate in (Path(sys.executable).parent / 'rosdep', shutil.which('rosdep')):
        if candidate and Path(candidate).exists():
            return str(candidate)
    pytest.skip('rosdep is not installed (pip install rosdep)')


@pytest.mark.slow
def test_rosdep_resolves_every_key(tmp_path):
    """The real rosdep against the checkout: a local sources list, `rosdep update`,
    `rosdep keys --from-paths`, `rosdep resolve` of every key."""
    root = _checkout()
    rosdep = _rosdep()
    sources = tmp_path / 'sources.list.d'
    sources.mkdir()
    (sources / '20-local.list').write_text(''.join(
        f'yaml file://{root}/rosdep/{name}\n' for name in ('base.yaml', 'python.yaml',
                                                            'ruby.yaml')))
    env = dict(os.environ, ROSDEP_SOURCE_PATH=str(sources), ROS_HOME=str(tmp_path / 'home'),
               ROS_DISTRO=DISTRO, ROSDISTRO_INDEX_URL=f'file://{root}/index-v4.yaml')
    run = dict(env=env, capture_output=True, text=True, timeout=600)
    update = subprocess.run([rosdep, 'update', '--rosdistro', DISTRO], **run)
    assert update.returncode == 0, update.stderr[-2000:]
    listed = subprocess.run([rosdep, 'keys', '--from-paths', str(REPO), '--ignore-src'], **run)
    assert listed.returncode == 0, listed.stderr[-2000:]
    keys = sorted(set(listed.stdout.split()))
    assert sorted(_keys(_manifests())) == keys
    resolved = subprocess.run([rosdep, 'resolve', *keys, f'--os={OS_NAME}:{OS_VERSION}',
                               f'--rosdistro={DISTRO}'], **run)
    assert resolved.returncode == 0, resolved.stderr[-3000:]
    named = [line[len('#ROSDEP['):-1] for line in resolved.stdout.splitlines()
             if line.startswith('#ROSDEP[')]
    assert named == keys, resolved.stdout
    assert resolved.stdout.count('#apt') + resolved.stdout.count('#pip') == len(keys)
