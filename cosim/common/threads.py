"""How many threads the compiled kernels may use in one trial (``COSIM_THREADS``).

The kernels that run UAV rows in parallel (``numba.prange``, teams of two UAVs and more: the filters'
camera frame, the sequential fold, and the reweighting and relocation after fusion) touch only their own
row and draw only from that UAV's own generator, so a trial's result is the same for any thread count. Default: all cores (numba's own default); sweep worker processes use 1, since the workers
already fill the cores. ``COSIM_THREADS=N`` overrides both.
"""

from __future__ import annotations

import os


def set_threads(n: int | None = None) -> int:
    """Use ``n`` threads (None: ``COSIM_THREADS``, else every core numba may use); returns the count set."""
    import numba

    if n is None:
        env = os.environ.get("COSIM_THREADS")
        if env:
            try:
                n = int(env)
            except ValueError:
                from cosim.common.errors import UserError

                raise UserError(f"must be a positive integer, got {env!r}", key="COSIM_THREADS") from None
    top = int(numba.config.NUMBA_NUM_THREADS)
    n = top if n is None else max(1, min(int(n), top))
    numba.set_num_threads(n)
    return n
