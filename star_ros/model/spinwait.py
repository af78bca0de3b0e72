"""Waiting for another thread without the GIL and without sleeping: a compiled (numba,
nogil) loop that polls one int64 flag with atomic loads for a bounded number of turns.

Why: on this project's 2-vCPU VMs a thread that sleeps on a lock (futex) takes ~35 us to
wake when its vCPU went idle, and an EM iteration hands work to the team ~20 times
(bench/bench_parallel.py).  A thread that polls keeps its core awake, and sees the flag
within a cache-line transfer.  A Python polling loop would hold the GIL the other thread
needs; this one runs with the GIL released.  The polling is bounded: past it the caller
blocks on its lock as before (:mod:`.threadteam`), so an idle team costs nothing.
"""
from __future__ import annotations

import platform
import time

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ['poll_until_changed', 'polls_per_second']

#: x86's PAUSE in the polling loop (spares the sibling hyper-thread and the memory order
#: machine); on other CPUs the loop is plain loads
_X86 = platform.machine().lower() in ('x86_64', 'amd64', 'i386', 'i686')


@intrinsic
def _load_acquire(typingctx, flags, i):
    """flags[i] (int64 array) read by an atomic load with acquire order."""
    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.load_atomic(builder.gep(ary.data, [args[1]]), 'acquire', 8)
    return types.int64(flags, i), codegen


@intrinsic
def _store_release(typingctx, flags, i, value):
    """flags[i] = value by an atomic store with release order."""
    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        builder.store_atomic(args[2], builder.gep(ary.data, [args[1]]), 'release', 8)
        return context.get_dummy_value()
    return types.void(flags, i, value), codegen


@intrinsic
def _cpu_relax(typingctx):
    def codegen(context, builder, signature, args):
        if _X86:
            pause = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), []), 'llvm.x86.sse2.pause')
            builder.call(pause, [])
        return context.get_dummy_value()
    return types.void(), codegen


@njit(cache=True, nogil=True)
def poll_until_changed(flags, i_store, value, i_wait, seen, polls):
    """With the GIL released: first ``flags[i_store] = value`` (release order; skipped for
    ``i_store < 0``), then poll ``flags[i_wait]`` up to ``polls`` times; True as soon as it
    is no longer ``seen``, False if it still is after the last poll.  ``flags`` an int64
    array.  Storing inside the call means the store is seen only once this thread has let
    the GIL go: the thread that waits for it can take the GIL at once."""
    if i_store >= 0:
        _store_release(flags, i_store, value)
    for _ in range(polls):
        if _load_acquire(flags, i_wait) != seen:
            return True
        _cpu_relax()
    return _load_acquire(flags, i_wait) != seen


_RATE: list = []


def polls_per_second() -> float:
    """Polls of :func:`poll_until_changed` per second on this machine (measured once per
    process, ~1 ms): what turns a polling time into a count."""
    if not _RATE:
        flags = np.zeros(1, np.int64)
        poll_until_changed(flags, -1, 0, 0, 0, 1)                 # compiled or loaded
        n = 20_000
        t0 = time.perf_counter()
        poll_until_changed(flags, -1, 0, 0, 0, n)
        _RATE.append(n / max(time.perf_counter() - t0, 1e-6))
    return _RATE[0]
