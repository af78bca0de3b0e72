"""Phase names of a node's outputs: the ``phase_names`` parameter, else the model's or the
task spec's, else ``phase_0 .. phase_<K-1>``."""
from __future__ import annotations

from .errors import StartupError

__all__ = ['checked_phase_names', 'default_phase_names']


def default_phase_names(n_phases: int, *candidates) -> list[str]:
    """The first candidate list that names all ``n_phases`` phases, else
    ``phase_0 .. phase_<K-1>`` (a candidate of the wrong length is passed over, not taken
    as a reason to drop the others)."""
    for c in candidates:
        if c and len(c) == n_phases:
            return [str(v) for v in c]
    return [f'phase_{i}' for i in range(n_phases)]


def checked_phase_names(n_phases: int, param, *fallbacks) -> list[str]:
    """``param`` (the node's ``phase_names`` parameter) if set, which must name exactly
    ``n_phases`` phases (StartupError otherwise), else :func:`default_phase_names` of the
    fallbacks (model metadata, task spec)."""
    if param:
        if len(param) != n_phases:
            raise StartupError(f'parameter phase_names: {len(param)} names '
                               f'({", ".join(map(str, param))}) for a model of {n_phases} phases')
        return [str(v) for v in param]
    return default_phase_names(n_phases, *fallbacks)
