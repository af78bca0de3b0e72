"""The ROS sandbox environment: the user's ROS_DOMAIN_ID and discovery range are honoured, a
per-process domain only when none is set, ROS_HOME/ROS_LOG_DIR of the run's own."""
import os

from star_ros.nodes.runtime.sandbox import SANDBOX_DOMAINS, enter_sandbox, sandbox_env


def test_the_users_domain_and_discovery_range_are_kept(tmp_path):
    env = sandbox_env(tmp_path, base={'ROS_DOMAIN_ID': '42', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert env['ROS_DOMAIN_ID'] == '42'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


def test_without_a_domain_one_per_process_on_loopback(tmp_path):
    env = sandbox_env(tmp_path, base={})
    assert int(env['ROS_DOMAIN_ID']) == SANDBOX_DOMAINS[os.getpid() % len(SANDBOX_DOMAINS)]
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['PYTHONUNBUFFERED'] == '1'


def test_an_explicit_domain_wins_over_the_users(tmp_path):
    assert sandbox_env(tmp_path, domain_id=7, base={'ROS_DOMAIN_ID': '42'})['ROS_DOMAIN_ID'] == '7'


def test_home_and_log_dir(tmp_path):
    env = sandbox_env(tmp_path / 'h', base={'ROS_HOME': '/elsewhere'})
    assert env['ROS_HOME'] == str(tmp_path / 'h')
    assert env['ROS_LOG_DIR'] == str(tmp_path / 'h' / 'log') and (tmp_path / 'h' / 'log').is_dir()
    kept = sandbox_env(base={'ROS_HOME': str(tmp_path), 'ROS_LOG_DIR': str(tmp_path / 'logs')})
    assert kept['ROS_HOME'] == str(tmp_path) and kept['ROS_LOG_DIR'] == str(tmp_path / 'logs')
    made = sandbox_env(base={})
    assert os.path.isdir(made['ROS_LOG_DIR']) and made['ROS_LOG_DIR'].startswith(made['ROS_HOME'])


def test_pythonpath_goes_in_front(tmp_path):
    env = sandbox_env(tmp_path, pythonpath=['/repo'], base={'PYTHONPATH': '/other'})
    assert env['PYTHONPATH'] == os.pathsep.join(['/repo', '/other'])
    assert sandbox_env(tmp_path, pythonpath=['/repo'], base={})['PYTHONPATH'] == '/repo'


def test_the_test_session_runs_in_the_sandbox(monkeypatch, tmp_path):
    # conftest entered the sandbox before any test: this process has a domain and a home
    assert os.environ['ROS_DOMAIN_ID'].isdigit() and os.path.isdir(os.environ['ROS_LOG_DIR'])
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    for key in ('ROS_HOME', 'ROS_LOG_DIR', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION'):
        monkeypatch.setenv(key, os.environ[key])       # restored after the test
    enter_sandbox(tmp_path)
    assert os.environ['ROS_DOMAIN_ID'] == '42' and os.environ['ROS_HOME'] == str(tmp_path)
