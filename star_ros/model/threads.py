"""BLAS thread limit for the batch methods (threadpoolctl).

The EM workload is skinny matrix products (N x 15 by 15) and tiny solves: multi-threaded
BLAS gains nothing there and, on a small shared machine, loses several-fold to thread
contention.  :func:`blas_threads` limits every BLAS loaded in the process to
``STAR_ROS_BLAS_THREADS`` threads (default 1; 0 leaves them alone) inside a ``with`` block and
restores the previous counts afterwards.  The controller is built once (finding the loaded
libraries costs milliseconds; limiting them then costs microseconds).

threadpoolctl is optional (pip installs it with star_ros; rosdep has no key for it): without
it the BLAS thread counts are left alone, with one warning, and results are the same.
"""
from __future__ import annotations

import contextlib
import functools
import os

__all__ = ['blas_threads', 'blas_controller', 'blas_limited']

_controller = None


def blas_controller():
    """The process's threadpoolctl controller (scipy.optimize's BLAS loaded first); None
    when threadpoolctl is not installed."""
    global _controller
    if _controller is None:
        import scipy.optimize  # noqa: F401  (loads scipy's bundled BLAS)
        try:
            from threadpoolctl import ThreadpoolController
        except ModuleNotFoundError:
            import logging
            logging.getLogger('star_ros.model').warning(
                'threadpoolctl is not installed (pip install threadpoolctl): BLAS threads are '
                'not limited, EM may run slower on a machine with many cores')
            _controller = False
        else:
            _controller = ThreadpoolController()
    return _controller or None


@contextlib.contextmanager
def blas_threads(n: int | None = None):
    if n is None:
        n = int(os.environ.get('STAR_ROS_BLAS_THREADS', '1') or 0)
    controller = blas_controller() if n > 0 else None
    if controller is None:
        yield
        return
    with controller.limit(limits=n, user_api='blas'):
        yield


def blas_limited(fn):
    """Run a batch method inside :func:`blas_threads` (BLAS limited, see there)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with blas_threads():
            return fn(*args, **kwargs)
    return wrapper
