"""Read-only arrays: what the engine hands out (state views, messages) cannot be written by the reader."""

from __future__ import annotations

import numpy as np


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (``writeable=False``; the data is shared, not copied)."""
    v = np.asarray(a).view()
    v.flags.writeable = False
    return v


def frozen(a: np.ndarray) -> np.ndarray:
    """``a`` itself, made read-only: for an array the caller has just made and hands out (no view needed)."""
    a.flags.writeable = False
    return a
