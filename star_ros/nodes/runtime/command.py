"""``main`` of a node: ``--help``, ``--write-config FILE`` and ``--markdown`` from its parameter
table, else the node run by :func:`run_node`.  Start-up errors (:class:`StartupError`) print ONE
line ``<node>: error: <reason>`` and exit with status 2.
"""
from __future__ import annotations

import sys
from typing import Any, Callable, Sequence

from .params import Param, render_help, render_markdown, render_yaml
from .spin import run_node

__all__ = ['node_main', 'split_ros_args', 'wants_help']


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
