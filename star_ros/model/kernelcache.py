"""numba's on-disk cache for the kernels compiled once per number of phases.

numba keeps one index file per function (by its qualified name) and numbers the data files
of the function's entries.  Two processes compiling *different* entries of one function at
the same time (the per-K recursions of two fits with different K, say the demo's parallel
seeds) can both take the next free number: the index may then name a data file that holds
the other entry's code, which loads as a crash (``SystemError ... 'descr' is NULL``) or as
wrong code.  And a cached function is recompiled when its own source file changes, not when
a function it inlines from another file does.  So every per-K kernel is cached under a name
of its own: its K and a digest of the source files its compiled code comes from.  Processes
that compile the same name at once write the same bytes, which numba replaces atomically.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Callable, Sequence

from numba import njit

__all__ = ['cached_kernel', 'source_digest']


@functools.lru_cache(maxsize=None)
def source_digest(paths: tuple) -> str:
    """12 hex digits of the SHA-256 of the files' bytes, in this order."""
    h = hashlib.sha256()
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:12]


def cached_kernel(fn: Callable, K: int, sources: Sequence[str]) -> Callable:
    """``fn`` compiled by numba (nogil, cached on disk) under the name
    ``<qualname>_K<K>_<digest of sources>``; ``sources`` the files of the module ``fn`` is
    defined in and of every module whose functions it inlines or calls."""
    fn.__qualname__ = f'{fn.__qualname__}_K{int(K)}_{source_digest(tuple(map(str, sources)))}'
    return njit(cache=True, nogil=True)(fn)
