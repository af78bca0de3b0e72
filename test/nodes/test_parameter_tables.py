"""The nodes' parameter tables against what is generated from them: config/<node>.yaml, the
reference tables of docs/ros.md, and --help (which needs no ROS)."""
import subprocess

from ros_helpers import PY, REPO


def test_config_files_match_the_parameter_tables():
    from star_ros.nodes import estimator, recorder
    from star_ros.nodes.runtime import render_markdown, render_yaml
    for mod, name in ((estimator, 'estimator'), (recorder, 'recorder')):
        text = (REPO / 'config' / f'{name}.yaml').read_text()
        assert text == render_yaml(name, mod.PARAMS, mod.INTRO), \
            f'regenerate: python -m star_ros.nodes.{name} --write-config config/{name}.yaml'
        import yaml
        params = yaml.safe_load(text)['/**']['ros__parameters']
        assert list(params) == [p.name for p in mod.PARAMS]
        assert render_markdown(mod.PARAMS) in (REPO / 'docs' / 'ros.md').read_text(), \
            f'docs/ros.md: paste `python -m star_ros.nodes.{name} --markdown`'
    from star_ros.nodes import sim
    assert render_markdown(sim.PARAMS) in (REPO / 'docs' / 'ros.md').read_text(), \
        'docs/ros.md: paste `python -m star_ros.nodes.sim --markdown`'


def test_help_without_ros(tmp_path):
    """--help answers without rclpy.init (which would create the ROS log directory)."""
    import os
    log = tmp_path / 'never'
    p = subprocess.run([PY, '-m', 'star_ros.nodes.estimator', '--help'], capture_output=True,
                       text=True, timeout=30, env=dict(os.environ, ROS_LOG_DIR=str(log)))
    assert not log.exists()
    assert p.returncode == 0 and 'model_file' in p.stdout and 'phase/change' in p.stdout
    assert 'star_ros/msg/PhaseEstimate' in p.stdout
