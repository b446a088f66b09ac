"""Structs for the compiled kernels: a fixed bundle of arrays and numbers passed as one argument.

A kernel that needs the road network, a filter's particles or a camera frame's footprints takes each as
one struct (a numba ``StructRef``) instead of a dozen arrays: ``net.lut_x[q]`` in the kernel, one argument
at the call. Passing a struct costs less than passing its members one by one (numba unboxes one pointer),
and the kernels' signatures stay short.

A struct is declared with :func:`declare` (its type class, its proxy class and its field names) and built
from Python by a compiled maker of its own module (``@numba.njit(cache=True) def make(fields): return
Proxy(*fields)``): numba's own constructor would compile anew in every process (about a second), the
maker is cached like every kernel. Build a struct once (per network, per filter bank, per planner) and
keep the numpy arrays it holds: the kernels write into those arrays, and Python reads them there (a
struct's fields are not meant to be read from Python).
"""

from __future__ import annotations

from numba.core import types
from numba.experimental import structref


class KernelStruct(types.StructRef):
    """Base of the kernels' struct types: fields typed by value (no literal types)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


def declare(type_class: type, proxy_class: type, fields: tuple[str, ...]) -> None:
    """Register ``type_class`` (a :class:`KernelStruct` subclass) and bind ``proxy_class`` to it with ``fields``."""
    structref.register(type_class)
    structref.define_proxy(proxy_class, type_class, list(fields))


Proxy = structref.StructRefProxy
