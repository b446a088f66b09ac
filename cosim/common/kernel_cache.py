"""Numba's on-disk cache of cosim's kernels, kept fresh across modules.

Numba keys a cached kernel on its own source file only. A kernel compiled with another module's kernel
inlined (the belief worker's rows run :func:`cosim.belief.particles.frame_row`; the eig planner runs the
filters' motion model) keeps the old machine code after that other module changes, and says nothing: an
edit to ``particles.py`` did not reach the worker, whose cached rows ran the previous kernels. Importing
this module (every module with cached kernels does, before its first kernel) makes the key of each cosim
kernel its own file *and* :func:`kernel_digest`, a hash of every cosim source that uses numba: any change to
any kernel source recompiles every cosim kernel once (about a minute), and never runs stale code.

Kernels of other packages keep numba's own locators. If numba's internals ever move
(``numba.core.caching.CacheImpl._locator_classes``), :func:`install` leaves numba's behaviour as it is and
:data:`INSTALLED` is False.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

#: the cosim package folder (the sources :func:`kernel_digest` reads)
PACKAGE_DIR = Path(__file__).resolve().parent.parent


def kernel_digest(root: Path = PACKAGE_DIR) -> bytes:
    """SHA-256 over the relative path and bytes of every ``*.py`` under ``root`` that mentions numba, in sorted
    path order (``__pycache__`` skipped)."""
    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*.py")):
        if "__pycache__" in p.parts:
            continue
        data = p.read_bytes()
        if b"numba" in data:
            h.update(p.relative_to(root).as_posix().encode() + b"\0")
            h.update(hashlib.sha256(data).digest())
    return h.digest()


@functools.lru_cache(maxsize=1)
def _digest() -> bytes:
    return kernel_digest()


def _in_package(py_file) -> bool:
    try:
        return Path(py_file).resolve().is_relative_to(PACKAGE_DIR)
    except (OSError, ValueError, TypeError):
        return False


def _keyed(base: type) -> type:
    """A subclass of numba's locator ``base`` that takes only cosim's functions and adds the digest to their
    source stamp."""

    def get_source_stamp(self):
        return (base.get_source_stamp(self), _digest())

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _in_package(py_file):
            return None
        return super(new, cls).from_function(py_func, py_file)

    new = type(f"Cosim{base.__name__}", (base,), {"get_source_stamp": get_source_stamp,
                                                   "from_function": from_function, "__module__": __name__})
    return new


def install() -> bool:
    """Put the keyed locators before numba's own (once per process); True if they are in place."""
    try:
        from numba.core import caching

        classes = caching.CacheImpl._locator_classes
        if any(getattr(c, "__module__", None) == __name__ for c in classes):
            return True
        mixin = caching._SourceFileBackedLocatorMixin
        ours = [_keyed(c) for c in classes if issubclass(c, mixin)]
        classes[:0] = ours
        return bool(ours)
    except (ImportError, AttributeError, TypeError):
        return False


#: whether cosim's kernels are keyed on :func:`kernel_digest` in this process
INSTALLED = install()
