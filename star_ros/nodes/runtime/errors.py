"""The one-line start-up error of the star_ros nodes (shared by the parameter table, the
message imports and the spin loop)."""
from __future__ import annotations

__all__ = ['StartupError', 'one_line']


class StartupError(RuntimeError):
    """A node cannot start; the message is the one-line reason."""


def one_line(exc) -> str:
    """An exception's message on one line (for one-line errors and logs)."""
    return ' '.join(str(exc).split())
