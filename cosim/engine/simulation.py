"""The engine: one search trial, SUMO and the UAV controller in lockstep on one clock, as a steppable object.

:class:`Simulation` is what users hold: set-up, stepping, the end and the summary. Its parts: the builder
that turns the scenario into components (:mod:`cosim.engine.build`), the loop that runs them tick by tick
in the paper's order (:mod:`cosim.engine.loop`: flight and planning, SUMO, cameras and filters, radio and
fusion, observers), and the record of what happened (:mod:`cosim.engine.record`). Stepping tick by tick
gives the same trial as :meth:`Simulation.run`, bit for bit.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from cosim.agents.camera import CameraFrame
from cosim.common.arrays import readonly
from cosim.common.errors import UserError
from cosim.config.scenario import Scenario, load_scenario
from cosim.engine import loop
from cosim.engine.build import TrialParts, build
from cosim.engine.loop import CHECK_TICKS
from cosim.engine.observers import Observer
from cosim.engine.record import TrialRecord, summary
from cosim.engine.runner import Interruptible, LiveSimulationError, Runner
from cosim.engine.state import State
from cosim.planning import PlanView
from cosim.planning.team import TeamState
from cosim.world.cache import scenario_network

STATUSES = ("captured", "censored", "interrupted", "failed", "timeout")


class Simulation:
    """One search trial that can be stepped, looked at and run to its end (docs/api.md).

    ``scenario``: a :class:`~cosim.config.scenario.Scenario`, a file, or None (the built-in lab grid); ``seed``
    the world seed, ``agent_seed`` (default: ``seed``) the agents'; ``observers`` are called in order;
    ``runner`` shares SUMO and loaded networks with other trials; ``trial_timeout_s`` ends the trial as
    "timeout" after that much wall time from :meth:`reset`; ``external_decisions``: the paths come from
    outside (:meth:`decide`, ``cosim.env``). libsumo allows one live ``Simulation`` per process.
    """

    _live: "Simulation | None" = None  # libsumo is process-global: at most one live trial

    def __init__(self, scenario: Scenario | str | Path | None = None, seed: int = 1, agent_seed: int | None = None,
                 observers: Iterable[Observer] = (), *, runner: Runner | None = None,
                 trial_timeout_s: float | None = None, external_decisions: bool = False):
        self.scenario = sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        for key, v in (("seed", seed), ("agent_seed", agent_seed)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0):
                raise UserError(f"must be a non-negative integer, got {v!r}", key=key)
        self.seed = int(seed)
        self.agent_seed = int(seed if agent_seed is None else agent_seed)
        self.observers: list[Observer] = list(observers)
        self.trial_timeout_s = trial_timeout_s
        self._own_runner = runner is None
        self.runner = runner if runner is not None else Runner()
        self.t_start = time.perf_counter()
        self.net = self.runner.network(scenario_network(sc))
        self.U, self.dt, self.tick = sc.agents.count, sc.sim.dt, 0
        self.max_ticks = int(round(sc.sim.max_time_s / self.dt))
        self.cam_period, self.comm_period = sc.ticks(sc.camera.rate_hz), sc.ticks(sc.comms.rate_hz)
        self.parts: TrialParts | None = None  #: the components (:mod:`cosim.engine.build`), once set up
        self.record: TrialRecord | None = None  #: what happened so far
        self._status: str | None = None  # None: not set up; "running"; then a final status
        self._summary: dict[str, Any] | None = None
        self.error: str | None = None
        self.startup_s: float | None = None
        self._interrupt: Interruptible | None = None
        self._loop_wall, self._step_t0 = 0.0, None
        #: decisions from outside (cosim.env): the loop pauses where a UAV needs a path and at camera frames
        self.external = bool(external_decisions)
        self.actions: dict[int, np.ndarray] = {}  # external mode: each deciding UAV's path, set before resuming
        self.pending: dict[int, PlanView] = {}  # external mode: the views of the UAVs that must decide now
        self._gen = None
        self.state = State(self)

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    @property
    def loop_wall_time_s(self) -> float:
        """Wall time spent stepping so far (the loop, without the set-up), s."""
        running = time.perf_counter() - self._step_t0 if self._step_t0 is not None else 0.0
        return self._loop_wall + running

    @property
    def done(self) -> bool:
        """The trial has ended (any final status)."""
        return self._status not in (None, "running")

    @property
    def status(self) -> str | None:
        """None before :meth:`reset`, ``"running"``, then one of :data:`STATUSES`."""
        return self._status

    @property
    def planners(self) -> list:
        """The UAVs' planners (once set up)."""
        return self.parts.planners

    def close(self) -> None:
        """End the trial (as "interrupted" if it still runs) and release SUMO."""
        if self._status == "running":
            self._finish("interrupted")
        if Simulation._live is self:
            Simulation._live = None
        if self._own_runner:
            self.runner.close()

    def reset(self) -> State:
        """Set the trial up from its seeds: start (or reload) SUMO, insert the target, place the UAVs,
        draw the filters' priors and plan every UAV's first path. Returns :attr:`state`."""
        live = Simulation._live
        if live is not None and live is not self:
            raise LiveSimulationError("another cosim Simulation is live in this process (libsumo runs one "
                                      "simulation per process); close() it first, or run trials one after another")
        if self._status is not None:
            raise RuntimeError("this Simulation was already set up; make a new one for another trial "
                               "(pass runner= to keep SUMO and the network loaded)")
        Simulation._live = self
        self.t_start = time.perf_counter()
        self._status = "running"
        try:
            self._setup()
        except BaseException as exc:
            self._fail(exc)
            raise
        self.startup_s = time.perf_counter() - self.t_start
        return self.state

    def _setup(self) -> None:
        sc, U = self.scenario, self.U
        self._timers = [o for o in self.observers if o.timing]
        self.parts = p = build(sc, self.net, self.runner.traffic_for(self.net, self.dt), self.seed, self.agent_seed,
                               cores=self.runner.cores, timed=bool(self._timers))
        self.pose, self.record = p.pose, TrialRecord(U)
        self.frame: CameraFrame | None = None
        self.frames: list[CameraFrame] = []  # since the last comms tick, for rules that use them
        self.messages = None
        self.in_footprint = np.zeros(U, dtype=bool)
        #: team coordination (planner.team): the plans and poses team mates sent
        self.team_state = TeamState(U, sc.planner.team, sc.planner.partition_weight)
        self._sim_every = [self.cam_period, self.comm_period, CHECK_TICKS]
        self._every = self._sim_every + [int(q) for o in self.observers for q in o.periods(self)]
        p.traffic.lookahead_s = min(self._sim_every) * self.dt
        self._plan_s = 0.0  # planning wall time so far (timed runs only)
        self._deadline = None if self.trial_timeout_s is None else self.t_start + self.trial_timeout_s
        for o in self.observers:
            o.on_start(self)
        self._first = p.team.step(0.0)  # the first legs
        if not self.external:  # (decided from outside, they are the env's first decisions)
            timers, self._timers = self._timers, []  # start-up: not in the stage times
            for i in self._first:
                loop.plan(self, int(i))
            self._timers = timers
            self._first = ()

    # ------------------------------------------------------------- stepping
    def step(self, ticks: int = 1) -> bool:
        """Advance up to ``ticks`` ticks of ``sim.dt`` (fewer if the trial ends); True while it runs."""
        if self._status is None:
            self.reset()
        if self.done:
            return False
        if self.external:
            raise RuntimeError("a Simulation with external decisions is driven by decide(), not step()")
        self._drive(loop.advance(self, min(self.tick + max(1, int(ticks)), self.max_ticks)))  # never pauses here
        return not self.done

    def _drive(self, steps):
        """Run the loop generator to its next pause and return what it yielded, or None once it stops (the
        range is done, or the trial ended: at ``sim.max_time_s`` as censored). Counts the loop's wall time;
        Ctrl-C ends the trial as "interrupted"; any other exception fails it and propagates."""
        self._step_t0 = time.perf_counter()
        try:
            return next(steps)
        except StopIteration:
            pass
        except KeyboardInterrupt:
            self._finish("interrupted")
        except BaseException as exc:
            self._fail(exc)
            raise
        finally:
            self._loop_wall += time.perf_counter() - self._step_t0
            self._step_t0 = None
        if self._status == "running" and self.tick >= self.max_ticks:
            self._finish("censored")
        return None

    def run(self) -> dict[str, Any]:
        """Run the trial to its end and return its summary; a trial that raises (a SUMO error, a planner's
        or fusion rule's exception) ends as "failed" with the error named. Ctrl-C ends it as
        "interrupted" at its next event."""
        try:
            with Interruptible() as self._interrupt:
                if self._status is None:
                    self.reset()
                while self.step(self.max_ticks):
                    pass
        except (UserError, LiveSimulationError):
            raise
        except Exception:  # noqa: BLE001 - recorded in the summary by _fail
            pass
        finally:
            self._interrupt = None
        return self.summary()

    def decide(self) -> tuple[int, ...] | None:
        """External-decision mode (``cosim.env``): run to the next pause and return the UAVs that must choose
        a path now (their views in :attr:`pending`; set :attr:`actions` before the next call), or ``()`` at
        a camera frame, or None when the trial has ended."""
        if self._status is None:
            self.reset()
        if self.done:
            return None
        if self._gen is None:
            self._gen = loop.advance(self, self.max_ticks)
        return self._drive(self._gen)

    # ---------------------------------------------------------------- the end
    def _finish(self, status: str) -> None:
        try:
            self.parts.backend.close()
        finally:
            self._status = status
            self._summary = None
        s = self.summary()
        for o in self.observers:
            o.on_end(self, s)

    def _fail(self, exc: BaseException) -> None:
        if self.parts is not None:
            self.parts.backend.abort()
        self._status = "failed"
        self.error = f"{type(exc).__name__}: {exc}"
        for o in self.observers:
            try:
                o.on_abort(self, exc)
            except Exception:  # noqa: BLE001 - the trial's own error is the one to report
                pass
        self.runner.close()  # SUMO may be in an unknown state: start afresh next time
        if Simulation._live is self:
            Simulation._live = None

    def summary(self) -> dict[str, Any]:
        """The trial's summary (the fields of the README's "Summary JSON"); final once the trial ended."""
        if self._summary is not None:
            return self._summary
        if self._status is None:
            raise RuntimeError("this Simulation has not been set up yet (reset(), step() or run())")
        s = summary(self)
        if self.done:
            self._summary = s
        return s


__all__ = ["Simulation", "STATUSES", "CHECK_TICKS", "readonly"]
