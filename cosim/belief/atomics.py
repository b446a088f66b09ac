"""The lock-free primitives of the belief worker (:mod:`cosim.belief.worker`): sequentially consistent atomic
loads, stores, compare-and-swap and fetch-and-add on an int64 array's elements, the CPU's spin-wait hint and
``sched_yield``, as numba intrinsics; and the spinning wait's back-off."""

from __future__ import annotations

import os
import platform

import numba
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source

X86 = platform.machine().lower() in ("x86_64", "amd64", "i686", "x86")


def item_ptr(context, builder, signature, args):
    """The address of ``arr[idx]``, the first two arguments of an intrinsic below."""
    aty = signature.args[0]
    ary = context.make_array(aty)(context, builder, args[0])
    return cgutils.get_item_pointer(context, builder, aty, ary, [args[1]])


@intrinsic
def atomic_load(typingctx, arr, idx):
    """``arr[idx]`` as a sequentially consistent atomic load (int64 array)."""
    sig = types.int64(arr, types.intp)

    def codegen(context, builder, signature, args):
        ptr = item_ptr(context, builder, signature, args)
        return builder.load_atomic(ptr, "seq_cst", 8)

    return sig, codegen


@intrinsic
def atomic_cas(typingctx, arr, idx, expected, new):
    """Compare-and-swap ``arr[idx]`` (int64 array): True if it held ``expected`` and now holds ``new``."""
    sig = types.boolean(arr, types.intp, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = item_ptr(context, builder, signature, args)
        res = builder.cmpxchg(ptr, args[2], args[3], "seq_cst", "seq_cst")
        return builder.extract_value(res, 1)

    return sig, codegen


def atomic_rmw(op: str, doc: str):
    """An intrinsic ``(arr, idx, val) -> old arr[idx]`` doing LLVM's sequentially consistent ``atomicrmw op``
    on an int64 array's element."""

    @intrinsic
    def rmw(typingctx, arr, idx, val):
        sig = types.int64(arr, types.intp, types.int64)

        def codegen(context, builder, signature, args):
            return builder.atomic_rmw(op, item_ptr(context, builder, signature, args), args[2], "seq_cst")

        return sig, codegen

    rmw.__doc__ = doc
    return rmw


atomic_store = atomic_rmw("xchg", "``arr[idx] = val`` atomically, sequentially consistent (the old value is returned).")
fetch_add = atomic_rmw("add", "Atomically add ``val`` to ``arr[idx]``; returns the old value.")


@intrinsic
def relax(typingctx):
    """The CPU's spin-wait hint (``pause`` on x86; nothing elsewhere)."""
    sig = types.void()

    def codegen(context, builder, signature, args):
        if X86:
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), []),
                                                "llvm.x86.sse2.pause")
            builder.call(fn, [])
        return context.get_dummy_value()

    return sig, codegen


POSIX = os.name == "posix"


@intrinsic
def sched_yield(typingctx):
    """``sched_yield()``: let another runnable thread have this core (POSIX; nothing elsewhere)."""
    sig = types.void()

    def codegen(context, builder, signature, args):
        if POSIX:
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.IntType(32), []), "sched_yield")
            builder.call(fn, [])
        return context.get_dummy_value()

    return sig, codegen


#: a spinning wait yields its core once every this many polls: on a free core ``sched_yield`` returns at once
#: (~0.3 us), and when the two threads share a core with other work the thread we wait for gets to run
YIELD_EVERY = 64


@numba.njit(nogil=True, cache=True, inline="always")
def backoff(n):  # pragma: no cover
    """Poll ``n`` of a spinning wait: the CPU's ``pause``, and every :data:`YIELD_EVERY` polls a ``sched_yield``."""
    relax()
    if n % YIELD_EVERY == YIELD_EVERY - 1:
        sched_yield()
