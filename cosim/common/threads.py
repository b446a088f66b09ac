"""How many threads the compiled kernels may use in one trial (``COSIM_THREADS``).

With two threads or more, a trial of up to 32 UAVs with a Hellinger rule on the disk radio runs its filters
and fusion on the belief worker (:mod:`cosim.belief.worker`): a second thread that takes each camera frame
and comms tick while the loop goes on with SUMO and flight, and that the loop helps once it must wait.
Other trials split the kernels' UAV rows over the threads (``numba.prange``: the filters' camera frame, the
sequential fold, and the reweighting and relocation after fusion). Either way every row touches only its
own slices and draws only from that UAV's own generator, so a trial's result is the same for any thread
count. Default: all cores (numba's own default); sweep worker processes use 1, since the workers already
fill the cores. ``COSIM_THREADS=N`` overrides both.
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
