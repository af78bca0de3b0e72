"""Two nodes of the same fully qualified name (a common launch mistake: both run, every
output arrives twice, one diagnostics status is fed by two nodes), from a graph query.  No
rclpy: the node hands over what the graph says."""
from __future__ import annotations

from typing import Iterable

__all__ = ['duplicate_problem']


def _fqn(name: str, namespace: str) -> str:
    return namespace.rstrip('/') + '/' + name


def duplicate_problem(names_and_namespaces: Iterable[tuple[str, str]], name: str,
                      namespace: str, publishers: Iterable[tuple[str, str, str]] = ()) -> str:
    """'' if this node's name is unique in the graph, else the problem in words.

    Parameters
    ----------
    names_and_namespaces
        ``(name, namespace)`` of every node in the graph (``get_node_names_and_namespaces``).
    name, namespace
        This node's.
    publishers
        ``(node name, namespace, endpoint gid)`` of the publishers on one of this node's
        output topics: the gids tell the nodes apart in the message.
    """
    fqn = _fqn(name, namespace)
    same = sum(1 for n, ns in names_and_namespaces if _fqn(n, ns) == fqn)
    if same < 2:
        return ''
    gids = sorted(g for n, ns, g in publishers if _fqn(n, ns) == fqn)
    which = f' (their publishers: {", ".join(gids)})' if len(gids) >= 2 else ''
    return (f'{same} nodes are named {fqn}: this one and {same - 1} other(s){which}; every '
            f'output arrives {same} times and this status is fed by {same} nodes -- give each '
            f'a namespace or a name of its own')
