"""cosim's benchmarks as library functions; ``tools/bench.py`` is their command line (and documents the keys).

Modules, by concern
    :mod:`~cosim.study.bench.context`
        :class:`Bench` (one run: the checkout, quick or full, its networks, scenarios and warm runner), the
        keys (:data:`KEYS`) and the rows' configurations.
    :mod:`~cosim.study.bench.kernels`
        One filter frame (ours and the plain reference's), one fusion, one plan, one line of sight.
    :mod:`~cosim.study.bench.trials`
        Whole trials in this process: rtf over seeds and repeats, rows compared on the same seeds, where a
        trial's time goes (stage timers, cProfile).
    :mod:`~cosim.study.bench.sweeps`
        A 2-worker sweep's trials per minute, one trial's peak memory.
    :mod:`~cosim.study.bench.scale`
        Swarm scale (up to 100 UAVs on grid30), one thread against two.
    :mod:`~cosim.study.bench.users`
        Trials as users run them (fresh processes, the default thread choice), quiet and beside a busy process.
    :mod:`~cosim.study.bench.compare`
        An older commit against this checkout, interleaved.
    :mod:`~cosim.study.bench.report`
        The printed report (the rows docs/benchmarks.md quotes).
    :mod:`~cosim.study.bench.suite`
        :func:`run_suite`: the keys asked for, in order.
"""

from .compare import compare_commits, compare_lines
from .context import KEYS, TRIAL_NET, Bench
from .report import machine, report
from .suite import run_suite

__all__ = ["Bench", "KEYS", "TRIAL_NET", "compare_commits", "compare_lines", "machine", "report", "run_suite"]
