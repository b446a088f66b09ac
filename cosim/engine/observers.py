"""Observers: code that watches a running :class:`~cosim.engine.simulation.Simulation` and never changes it.

The engine calls each observer's hooks at event ticks (every hook is optional; the base class does
nothing). Observers read ``sim.state`` (read-only views) and may ask for extra event ticks with
:meth:`Observer.periods`; such extra stops only look at the world, so they cannot change a run. An
observer that sets ``timing = True`` also receives the wall time of every stage of the loop through
:meth:`Observer.on_stage` (``"sumo"``, ``"flight"``, ``"planning"``, ``"filters"``, ``"fusion"``).

Built-in observers: :class:`Progress` (a progress line on stderr) and :class:`StageTimes` (stage wall
times, what ``tools/bench.py`` uses); the Rerun recorder is :class:`cosim.viz.RecorderObserver`.
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from cosim.belief.rules import CameraFrame, Messages

#: the :class:`~cosim.engine.simulation.Simulation` an observer watches (named here without importing it: the
#: engine's modules import in one direction, down from the simulation)
Simulation = Any

STAGES = ("sumo", "flight", "planning", "filters", "fusion")


class Observer:
    """Base class: override the hooks you need."""

    #: receive :meth:`on_stage` calls (timing costs two clock reads per stage; off by default)
    timing: bool = False

    def periods(self, sim: "Simulation") -> list[int]:
        """Extra event ticks wanted: every multiple of each period (in ticks of ``sim.dt``)."""
        return []

    def on_start(self, sim: "Simulation") -> None:
        """After the trial is set up (SUMO started, target inserted), before the first plans."""

    def on_plan(self, sim: "Simulation", uav: int) -> None:
        """UAV ``uav`` got a new path (``sim.state.paths[uav]``)."""

    def on_camera(self, sim: "Simulation", frame: "CameraFrame") -> None:
        """A camera frame was taken and the filters corrected (``frame.z``; truth in ``sim.state.in_footprint``)."""

    def on_comms(self, sim: "Simulation", msgs: "Messages", fused: Any) -> None:
        """Messages were delivered (``msgs``) and fused (``fused``: bool (U,), whose beliefs changed)."""

    def on_tick(self, sim: "Simulation") -> None:
        """At every event tick, after the camera, comms and fusion of that tick."""

    def on_end(self, sim: "Simulation", summary: dict[str, Any]) -> None:
        """The trial ended (captured, censored, interrupted or timeout); ``summary`` is its summary."""

    def on_abort(self, sim: "Simulation", error: BaseException) -> None:
        """The trial failed with ``error`` (the observer should leave nothing that looks whole)."""

    def on_stage(self, stage: str, seconds: float) -> None:
        """Wall time of one stage of the loop (only with ``timing = True``)."""


class Progress(Observer):
    """A short progress line on stderr (rewritten in place on a terminal, every 10 s otherwise)."""

    def __init__(self, stream=None):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.period = 0.5 if self.tty else 10.0
        self.last = time.perf_counter()

    def on_start(self, sim: "Simulation") -> None:
        self.last = time.perf_counter()

    def on_tick(self, sim: "Simulation") -> None:
        now = time.perf_counter()
        if now - self.last < self.period:
            return
        self.last = now
        st = sim.state
        wall = sim.loop_wall_time_s
        rtf = st.t / wall if wall > 0 else 0.0
        msg = f"  sim {st.t:7.1f} / {sim.scenario.sim.max_time_s:g} s  steps {st.tick}  {rtf:,.0f}x real time"
        print(("\r" + msg) if self.tty else msg, end="" if self.tty else "\n", file=self.stream, flush=True)

    def _clear(self) -> None:
        if self.tty:
            print("\r" + " " * 70 + "\r", end="", file=self.stream, flush=True)

    def on_end(self, sim: "Simulation", summary: dict[str, Any]) -> None:
        self._clear()

    def on_abort(self, sim: "Simulation", error: BaseException) -> None:
        self._clear()


class StageTimes(Observer):
    """Adds up the wall time of each stage of the loop, and counts the calls."""

    timing = True

    def __init__(self) -> None:
        self.seconds = {s: 0.0 for s in STAGES}
        self.calls = {s: 0 for s in STAGES}

    def on_stage(self, stage: str, seconds: float) -> None:
        self.seconds[stage] += seconds
        self.calls[stage] += 1
