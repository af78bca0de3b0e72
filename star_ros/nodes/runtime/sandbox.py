"""The ROS sandbox: the environment under which the tests, the benches and the live demo run
their nodes, so that runs on one machine never see each other.

* DDS discovery stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the
  user chose a range;
* the domain is the one asked for, else the user's ``ROS_DOMAIN_ID``, else one per process
  (``SANDBOX_DOMAINS``): shared-memory transport is not isolated by network namespaces, so
  distinct domains are what keeps parallel runs apart;
* ``ROS_HOME`` and ``ROS_LOG_DIR`` point at a writable directory of the run's own;
* child processes print unbuffered and use Fast DDS unless another RMW was chosen.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

__all__ = ['SANDBOX_DOMAINS', 'enter_sandbox', 'sandbox_env']

# Linux keeps the DDS ports of domains 0..101 below the ephemeral range; 0..9 are left to
# whatever else runs on the machine
SANDBOX_DOMAINS = range(10, 100)
ROS_KEYS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'ROS_HOME', 'ROS_LOG_DIR',
            'RMW_IMPLEMENTATION')


def sandbox_env(home: str | Path | None = None, *, domain_id: int | None = None,
                pythonpath: Sequence[str | Path] = (), base: Mapping[str, str] | None = None
                ) -> dict[str, str]:
    """The sandbox environment: ``base`` (default ``os.environ``) with the ROS variables set.

    ``home`` becomes ``ROS_HOME`` (logs in ``home/log``); without it, a ``ROS_HOME`` already
    set stays, else a new temporary directory is made.  ``pythonpath`` entries go in front of
    ``PYTHONPATH`` (a checkout the child processes must import)."""
    env = dict(os.environ if base is None else base)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    else:
        env.setdefault('ROS_DOMAIN_ID', str(SANDBOX_DOMAINS[os.getpid() % len(SANDBOX_DOMAINS)]))
    if home is not None:
        env['ROS_HOME'] = str(home)
        env['ROS_LOG_DIR'] = os.path.join(str(home), 'log')
    else:
        env.setdefault('ROS_HOME', tempfile.mkdtemp(prefix='star_ros_roshome_'))
        env.setdefault('ROS_LOG_DIR', os.path.join(env['ROS_HOME'], 'log'))
    os.makedirs(env['ROS_LOG_DIR'], exist_ok=True)
    env['PYTHONUNBUFFERED'] = '1'
    if pythonpath:
        env['PYTHONPATH'] = os.pathsep.join([str(p) for p in pythonpath]
                                            + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
    return env


def enter_sandbox(home: str | Path | None = None, *, domain_id: int | None = None,
                  pythonpath: Sequence[str | Path] = ()) -> dict[str, str]:
    """:func:`sandbox_env`, with its ROS variables also set in this process (before rclpy is
    imported, for nodes run in-process); returns the environment for child processes."""
    env = sandbox_env(home, domain_id=domain_id, pythonpath=pythonpath)
    os.environ.update({k: env[k] for k in ROS_KEYS})
    return env
