"""What trials share in one process (:class:`Runner`), and Ctrl-C made cooperative (:class:`Interruptible`)."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable

from cosim.common.threads import CoreMonitor
from cosim.world.network import RoadNetwork, load_network
from cosim.world.traffic import Traffic

if TYPE_CHECKING:  # pragma: no cover
    from cosim.config.scenario import Scenario
    from cosim.engine.observers import Observer


class LiveSimulationError(RuntimeError):
    """A second live Simulation in one process (libsumo runs one simulation per process)."""


class Interruptible:
    """Ctrl-C during a trial, made cooperative (a context manager; :meth:`Simulation.run` enters one).

    While a trial runs in the main thread with Python's default SIGINT handler, a first SIGINT only
    sets ``requested`` and the loop ends the trial as "interrupted" at its next event (within 5 ticks
    by default; at the first event if it came while the network loaded or the trial was set up); a
    second one raises KeyboardInterrupt at once. An exception raised asynchronously inside a compiled
    kernel's argument handling (numba unboxing a Generator runs Python code) can crash the process;
    a flag cannot. Entered inside another one (``run_trial`` and sweeps enter one before they build the
    trial, so a Ctrl-C while modules import or the network loads is cooperative too), it shares the
    outer one's flag."""

    def __init__(self) -> None:
        self._requested = False
        self._prev = None
        self._outer: "Interruptible | None" = None

    @property
    def requested(self) -> bool:
        return self._requested or (self._outer is not None and self._outer.requested)

    def _handler(self, signum, frame) -> None:
        if self._requested:
            raise KeyboardInterrupt
        self._requested = True

    def __enter__(self) -> "Interruptible":
        if threading.current_thread() is threading.main_thread():
            current = signal.getsignal(signal.SIGINT)
            if current is signal.default_int_handler:
                self._prev = signal.signal(signal.SIGINT, self._handler)
            elif isinstance(getattr(current, "__self__", None), Interruptible):
                self._outer = current.__self__
        return self

    def __exit__(self, *exc) -> None:
        if self._prev is not None:
            signal.signal(signal.SIGINT, self._prev)
            self._prev = None
        self._outer = None


class Runner:
    """What trials may share in one process: loaded networks, the one SUMO instance (libsumo allows one per
    process) and the measure of free cores (:class:`~cosim.common.threads.CoreMonitor`). Sweeps keep one per
    worker, so a trial's start-up is a SUMO reload, not a start."""

    def __init__(self) -> None:
        self._nets: dict[tuple[str, float], RoadNetwork] = {}
        self.traffic: Traffic | None = None
        self.cores = CoreMonitor()

    def network(self, path: Path) -> RoadNetwork:
        path = Path(path).resolve()
        key = (str(path), path.stat().st_mtime if path.exists() else 0.0)
        net = self._nets.get(key)
        if net is None:
            net = load_network(path)
            self._nets[key] = net
        return net

    def traffic_for(self, net: RoadNetwork, dt: float) -> Traffic:
        if self.traffic is None:
            self.traffic = Traffic(net, dt)
        else:
            self.traffic.net = net
            self.traffic.dt = dt
        return self.traffic

    def close(self) -> None:
        if self.traffic is not None:
            self.traffic.close()
            self.traffic = None

    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, sc: "Scenario", seed: int, agent_seed: int | None = None, *, observers: "Iterable[Observer]" = (),
            trial_timeout_s: float | None = None) -> dict[str, Any]:
        """Run one trial on this runner's SUMO and return its summary."""
        from cosim.engine.simulation import Simulation

        with Interruptible(), Simulation(sc, seed, agent_seed, observers, runner=self,
                                         trial_timeout_s=trial_timeout_s) as sim:
            return sim.run()


#: kept for code written against the first API
TrialRunner = Runner
