"""A :class:`Runner`: the resources trials share in one process (SUMO, networks, free cores), running trials."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Iterable

from cosim.engine.control import Interruptible
from cosim.engine.resources import Resources
from cosim.engine.simulation import Simulation

if TYPE_CHECKING:  # pragma: no cover
    from cosim.config.scenario import Scenario
    from cosim.engine.observers import Observer


class Runner(Resources):
    """:class:`~cosim.engine.resources.Resources` that run trials one after another (:meth:`run`): sweeps keep
    one per worker process, so a trial's start-up is a SUMO reload, not a start."""

    def __enter__(self) -> "Runner":
        return self

    def run(self, sc: "Scenario", seed: int, agent_seed: int | None = None, *, observers: "Iterable[Observer]" = (),
            trial_timeout_s: float | None = None) -> dict[str, Any]:
        """Run one trial on this runner's SUMO and return its summary."""
        with Interruptible(), Simulation(sc, seed, agent_seed, observers, runner=self,
                                         trial_timeout_s=trial_timeout_s) as sim:
            return sim.run()


#: kept for code written against the first API
TrialRunner = Runner
