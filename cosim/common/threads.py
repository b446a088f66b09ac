"""How many threads the compiled kernels may use in one trial (``COSIM_THREADS``), and how many cores are free.

With two threads or more, a trial's belief kernels may run on a second thread beside the loop (the belief
worker) or with their UAV rows split over the threads; :mod:`cosim.belief.backend` chooses, and a trial's
result is the same for any thread count. Default: all cores (numba's own default); sweep worker processes
and pytest-xdist workers use 1, since the workers already fill the cores. ``COSIM_THREADS=N`` overrides both.

A second thread pays only when it has a core of its own. :class:`CoreMonitor` measures how much of the
machine other processes use (``/proc/stat`` against this process's own CPU time), so a trial can keep its
kernels on the loop's thread while the machine is busy and take the second core back when it is free
(docs/benchmarks.md: beside one busy process, two threads ran a trial at a quarter of one thread's speed).
"""

from __future__ import annotations

import math
import os
import time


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


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _machine_busy_s() -> float | None:
    """CPU seconds the whole machine has spent busy (everything but idle and iowait, steal included) since boot,
    from ``/proc/stat``; None where there is no such file."""
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != b"cpu":
        return None
    ticks = [int(x) for x in fields[1:9]]  # user nice system idle iowait irq softirq steal
    busy = sum(ticks) - ticks[3] - ticks[4]
    return busy / os.sysconf("SC_CLK_TCK")


class CoreMonitor:
    """The cores other processes leave free beside this process's loop, measured between two calls.

    :meth:`free_cores` returns ``cores - 1 - others``, where ``others`` is the machine's busy CPU time (from
    ``/proc/stat``, which counts in 10 ms ticks) minus this process's own (all its threads), per second of wall
    time since the last measurement. Windows shorter than ``min_window_s`` keep the last estimate (the ticks
    are too coarse); ``inf`` until a first window has passed, or where ``/proc/stat`` does not exist.
    """

    def __init__(self, min_window_s: float = 0.05):
        self.min_window_s = float(min_window_s)
        self.cores = cores()
        self.estimate = math.inf
        self._last = self._sample()

    @staticmethod
    def _sample() -> tuple[float, float, float | None]:
        return time.perf_counter(), time.process_time(), _machine_busy_s()

    def free_cores(self) -> float:
        """Free cores beside this process's loop over the time since the last call that measured."""
        now = self._sample()
        (t0, own0, busy0), (t1, own1, busy1) = self._last, now
        if busy0 is None or busy1 is None:
            return self.estimate
        wall = t1 - t0
        if wall < self.min_window_s:
            return self.estimate
        others = max(0.0, (busy1 - busy0) - (own1 - own0)) / wall
        self.estimate = self.cores - 1.0 - others
        self._last = now
        return self.estimate
