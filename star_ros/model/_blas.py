"""Limit OpenBLAS threads during EM (no extra dependency).

The EM workload is skinny matrix products (N x 15 by 15) and tiny solves; multi-threaded
OpenBLAS gains nothing there and, on a small shared machine, loses several-fold to thread
contention (measured here: a 50-sequence fit 0.26 s with 1 thread vs 0.8-1.4 s with 2).
:func:`blas_threads` sets the thread count of every OpenBLAS loaded in the process (numpy's
and scipy's bundled copies) for the duration of a ``with`` block and restores it afterwards.
The count is ``STAR_ROS_BLAS_THREADS`` (default 1); 0 leaves OpenBLAS alone.  Where no
OpenBLAS is found (other BLAS, other OS) it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import sys

__all__ = ['blas_threads']

_SETTERS = ('scipy_openblas_set_num_threads64_', 'scipy_openblas_set_num_threads',
            'openblas_set_num_threads64_', 'openblas_set_num_threads')
_GETTERS = ('scipy_openblas_get_num_threads64_', 'scipy_openblas_get_num_threads',
            'openblas_get_num_threads64_', 'openblas_get_num_threads')
_libs = None
_n_modules = -1
_seen = {}


def _find():
    """OpenBLAS (setter, getter) pairs; rescanned when new modules were imported (scipy's
    copy is loaded lazily, on the first fit)."""
    global _libs, _n_modules
    if _libs is not None and len(sys.modules) == _n_modules:
        return _libs
    _n_modules = len(sys.modules)
    _libs = []
    try:
        with open('/proc/self/maps') as f:
            paths = {line.split()[-1] for line in f if 'openblas' in line.lower() and '/' in line}
    except OSError:
        return _libs
    for path in sorted(paths):
        if path in _seen:
            if _seen[path] is not None:
                _libs.append(_seen[path])
            continue
        _seen[path] = None
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, s) for s in _SETTERS if hasattr(lib, s)), None)
        getter = next((getattr(lib, g) for g in _GETTERS if hasattr(lib, g)), None)
        if setter is not None and getter is not None:
            setter.argtypes, setter.restype = [ctypes.c_int], None
            getter.argtypes, getter.restype = [], ctypes.c_int
            _seen[path] = (setter, getter)
            _libs.append((setter, getter))
    return _libs


@contextlib.contextmanager
def blas_threads(n: int | None = None):
    if n is None:
        try:
            n = int(os.environ.get('STAR_ROS_BLAS_THREADS', '1'))
        except ValueError:
            n = 1
    if n <= 0:
        yield
        return
    libs = _find()
    old = []
    for setter, getter in libs:
        try:
            old.append((setter, int(getter())))
            setter(int(n))
        except Exception:     # pragma: no cover - exotic builds
            pass
    try:
        yield
    finally:
        for setter, k in old:
            try:
                setter(k)
            except Exception:  # pragma: no cover
                pass
