"""The error of reading or writing a bag."""
from __future__ import annotations

__all__ = ['BagError']


class BagError(RuntimeError):
    """A bag could not be read or written; the message names the bag and the reason."""
