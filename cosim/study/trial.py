"""One trial with the usual trimmings: recording, progress, a wall-time limit (what ``cosim run`` does)."""

from __future__ import annotations

from typing import Any, Iterable

from cosim.config.scenario import Scenario
from cosim.engine import Interruptible, Observer, Progress, Runner, Simulation


def trial_observers(*, rrd: str | None = None, spawn: bool = False, progress: bool = False) -> list[Observer]:
    """The built-in observers for a recording (``rrd`` file and/or live viewer) and a progress line."""
    out: list[Observer] = []
    if progress:
        out.append(Progress())
    if rrd or spawn:
        from cosim.viz import RecorderObserver

        out.append(RecorderObserver(rrd, spawn=spawn))
    return out


def run_trial(sc: Scenario | str | None, seed: int, agent_seed: int | None = None, *, rrd: str | None = None,
              spawn: bool = False, progress: bool = False, trial_timeout_s: float | None = None,
              observers: Iterable[Observer] = (), runner: Runner | None = None) -> dict[str, Any]:
    """Run one trial to its end and return its summary.

    ``rrd`` records it into a Rerun file, ``spawn`` streams it to a live viewer, ``progress`` prints a
    progress line on stderr; ``observers`` are added after those. Without ``runner`` SUMO is started for
    this trial and closed after it.
    """
    with Interruptible():  # from here on a Ctrl-C ends the trial at its first event (imports, network load)
        obs = trial_observers(rrd=rrd, spawn=spawn, progress=progress) + list(observers)
        with Simulation(sc, seed, agent_seed, obs, runner=runner, trial_timeout_s=trial_timeout_s) as sim:
            return sim.run()
