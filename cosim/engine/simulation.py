"""The engine's public face: one trial, SUMO and the UAV controller in lockstep on one clock, as a steppable object.

:class:`Simulation` is what users hold: set-up, stepping, the end and the summary. It builds the trial's
components (:mod:`cosim.engine.build`), hands them to the :class:`~cosim.engine.trial.Trial` that owns the
run-time state and runs the loop in the paper's order (flight and decisions, SUMO, cameras and filters, radio
and fusion, observers), steps it, and reports what its record holds. Stepping tick by tick gives the same trial
as :meth:`Simulation.run`, bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from cosim.common.arrays import readonly
from cosim.common.errors import UserError
from cosim.config.scenario import Scenario, load_scenario
from cosim.engine.build import TrialParts, build
from cosim.engine.control import Interruptible, LiveSimulationError
from cosim.engine.decide import Decider, ExternalDecider, PlannerDecider
from cosim.engine.mission import make_mission
from cosim.engine.observers import Observer
from cosim.engine.record import TrialRecord, agent_counters
from cosim.engine.resources import Resources
from cosim.engine.state import State
from cosim.engine.summary import failed_summary, outcome, versions
from cosim.engine.trial import CHECK_TICKS, Trial
from cosim.world.cache import scenario_network

STATUSES = ("captured", "censored", "interrupted", "failed", "timeout")


class Simulation:
    """One trial that can be stepped, looked at and run to its end (docs/api.md).

    ``scenario``: a :class:`~cosim.config.scenario.Scenario`, a file, or None (the built-in lab grid); ``seed``
    the world seed, ``agent_seed`` (default: ``seed``) the agents'; ``observers`` are called in order;
    ``runner`` (a :class:`~cosim.engine.runner.Runner`) shares SUMO and loaded networks with other trials;
    ``trial_timeout_s`` ends the trial as "timeout" after that much wall time from :meth:`reset`;
    ``decider`` chooses the UAVs' paths (:mod:`cosim.engine.decide`; default: each UAV's planner);
    ``external_decisions=True`` is ``decider=ExternalDecider()``: the paths come from outside (:meth:`decide`,
    :meth:`step` with actions, ``cosim.env``). libsumo allows one live ``Simulation`` per process.
    """

    _live: "Simulation | None" = None  # libsumo is process-global: at most one live trial

    def __init__(self, scenario: Scenario | str | Path | None = None, seed: int = 1, agent_seed: int | None = None,
                 observers: Iterable[Observer] = (), *, runner: Resources | None = None,
                 trial_timeout_s: float | None = None, external_decisions: bool = False,
                 decider: Decider | None = None):
        self.scenario = sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        for key, v in (("seed", seed), ("agent_seed", agent_seed)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0):
                raise UserError(f"must be a non-negative integer, got {v!r}", key=key)
        if decider is not None and external_decisions:
            raise ValueError("give decider= or external_decisions=True, not both")
        self.seed = int(seed)
        self.agent_seed = int(seed if agent_seed is None else agent_seed)
        self.observers: list[Observer] = list(observers)
        self.trial_timeout_s = trial_timeout_s
        self._own_runner = runner is None
        self.runner = runner if runner is not None else Resources()
        self.t_start = time.perf_counter()
        self.net = self.runner.network(scenario_network(sc))
        self.U, self.dt = sc.agents.count, sc.sim.dt
        self.max_ticks = int(round(sc.sim.max_time_s / self.dt))
        self.cam_period, self.comm_period = sc.ticks(sc.camera.rate_hz), sc.ticks(sc.comms.rate_hz)
        #: who chooses the UAVs' paths (:mod:`cosim.engine.decide`)
        self.decider: Decider = (ExternalDecider() if external_decisions else
                                 decider if decider is not None else PlannerDecider())
        self.trial: Trial | None = None  #: the trial's run-time state and loop, once set up
        self._status: str | None = None  # None: not set up; "running"; then a final status
        self._summary: dict[str, Any] | None = None
        self.error: str | None = None
        self.startup_s: float | None = None
        self._loop_wall, self._step_t0 = 0.0, None
        self._steps = None  # the loop generator a pausing decider drives (decide(), step(actions))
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
    def external(self) -> bool:
        """The paths come from outside the loop (a pausing decider: ``cosim.env``, :meth:`step` with actions)."""
        return self.decider.pauses

    # the trial's state, read through its face (None / empty before set-up)
    @property
    def parts(self) -> TrialParts | None:
        """The components (:mod:`cosim.engine.build`), once set up."""
        return None if self.trial is None else self.trial.parts

    @property
    def record(self) -> TrialRecord | None:
        """What happened so far (:class:`~cosim.engine.record.TrialRecord`), once set up."""
        return None if self.trial is None else self.trial.record

    @property
    def tick(self) -> int:
        """Ticks of ``sim.dt`` simulated so far."""
        return 0 if self.trial is None else self.trial.tick

    @property
    def planners(self) -> list:
        """The UAVs' planners (once set up)."""
        return self.trial.parts.planners

    @property
    def team_state(self):
        """The team's coordination state (:class:`~cosim.planning.team.TeamState`), once set up."""
        return None if self.trial is None else self.trial.team_state

    @property
    def frames(self) -> list:
        """The camera frames since the last comms tick (kept for fusion rules that use them)."""
        return [] if self.trial is None else self.trial.frames

    @property
    def pending(self) -> dict:
        """A pausing decider: the views (:class:`~cosim.planning.base.PlanView`) of the UAVs that must decide now."""
        return {} if self.trial is None else self.trial.pending

    @property
    def actions(self) -> dict[int, np.ndarray]:
        """With external decisions: the paths given for the pending UAVs (set them before :meth:`decide`)."""
        if not isinstance(self.decider, ExternalDecider):
            raise RuntimeError("actions: this Simulation's paths come from its decider, not from outside")
        return self.decider.actions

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
        sc = self.scenario
        timed = any(o.timing for o in self.observers)
        parts = build(sc, self.net, self.runner.traffic_for(self.net, self.dt), self.seed, self.agent_seed,
                      cores=self.runner.cores, timed=timed)
        deadline = None if self.trial_timeout_s is None else self.t_start + self.trial_timeout_s
        self.trial = Trial(self, sc, self.net, parts, observers=self.observers,
                           mission=make_mission(sc.sim.mission), decider=self.decider, deadline=deadline,
                           free_cores=self.runner.cores.free_cores)
        for o in self.observers:
            o.on_start(self)
        self.trial.start()

    # ------------------------------------------------------------- stepping
    def step(self, ticks: int | Mapping[int, Any] = 1) -> bool:
        """Advance up to ``ticks`` ticks of ``sim.dt`` (fewer if the trial ends); True while it runs.

        With external decisions, ``step(actions)`` instead: ``actions`` maps each pending UAV (:attr:`pending`)
        to its path (edge indices from its junction); the loop runs on to its next pause (a decision or a camera
        frame, :meth:`decide`)."""
        if isinstance(ticks, Mapping):
            for i, path in ticks.items():
                self.give(int(i), path)
            return self.decide() is not None
        if self._status is None:
            self.reset()
        if self.done:
            return False
        if self.external:
            raise RuntimeError("a Simulation with external decisions is driven by decide() or step(actions), "
                               "not step(ticks)")
        self._drive(self.trial.advance(min(self.trial.tick + max(1, int(ticks)), self.trial.max_ticks)))
        return not self.done

    def _drive(self, steps):
        """Run the loop generator to its next pause and return what it yielded, or None once it stops (the
        range is done, or the trial ended: then with the status the loop gives it). Counts the loop's wall time;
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
        if self._status == "running" and self.trial.ended is not None:
            self._finish(self.trial.ended)
        return None

    def run(self) -> dict[str, Any]:
        """Run the trial to its end and return its summary; a trial that raises (a SUMO error, a planner's
        or fusion rule's exception) ends as "failed" with the error named. Ctrl-C ends it as
        "interrupted" at its next event."""
        try:
            with Interruptible() as interrupt:
                if self._status is None:
                    self.reset()
                if self.trial is not None:
                    self.trial.interrupt = interrupt
                while self.step(self.max_ticks):
                    pass
        except (UserError, LiveSimulationError):
            raise
        except Exception:  # noqa: BLE001 - recorded in the summary by _fail
            pass
        finally:
            if self.trial is not None:
                self.trial.interrupt = None
        return self.summary()

    # ------------------------------------------------------------ external decisions
    def decide(self) -> tuple[int, ...] | None:
        """External decisions (``cosim.env``): run to the next pause and return the UAVs that must choose a path
        now (their views in :attr:`pending`; give their paths with :meth:`give` or :attr:`actions` before the
        next call), or ``()`` at a camera frame, or None when the trial has ended."""
        if self._status is None:
            self.reset()
        if self.done:
            return None
        if not self.external:
            raise RuntimeError("decide(): this Simulation's paths come from its planners; use step()")
        if self._steps is None:
            self._steps = self.trial.advance(self.trial.max_ticks)
        return self._drive(self._steps)

    def give(self, i: int, path) -> None:
        """External decisions: UAV ``i``'s path (edge indices from its junction) at the current pause."""
        if not isinstance(self.decider, ExternalDecider):
            raise RuntimeError("give(): this Simulation's paths come from its decider, not from outside")
        if i not in self.pending:
            raise ValueError(f"UAV {i} is not deciding now (pending: {sorted(self.pending)})")
        self.decider.actions[i] = path

    def plan_pending(self, i: int) -> np.ndarray:
        """External decisions: pending UAV ``i`` decides now with its own planner, exactly as the loop of
        ``cosim run`` would at this tick (in id order with the others at the pause: the built-in policies of
        ``cosim.env``); returns its path, which it flies."""
        if i not in self.pending:
            raise ValueError(f"UAV {i} is not deciding now (pending: {sorted(self.pending)})")
        return self.trial.plan(i, self.trial.planner_decider)

    # ---------------------------------------------------------------- the end
    def _finish(self, status: str) -> None:
        try:
            self.trial.parts.backend.close()
        finally:
            self._status = status
            self._summary = None
        s = self.summary()
        for o in self.observers:
            o.on_end(self, s)

    def _fail(self, exc: BaseException) -> None:
        if self.trial is not None:
            self.trial.parts.backend.abort()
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
        s = self._make_summary()
        if self.done:
            self._summary = s
        return s

    def _make_summary(self) -> dict[str, Any]:
        sc, trial = self.scenario, self.trial
        if self._status == "failed":
            s = failed_summary(sc, self.seed, self.agent_seed, self.error, time.perf_counter() - self.t_start)
        else:
            wall_loop = self.loop_wall_time_s
            t = trial.tick * self.dt
            rec, parts = trial.record, trial.parts
            s = outcome(sc, self.seed, self.agent_seed, status=self._status, acquisition=rec.acquisition,
                        localized=rec.localized, captured_by=rec.captured_by, t=t, steps=trial.tick,
                        reinsertions=int(parts.traffic.reinsertions), map_size_m=float(self.net.area_size_m),
                        comm_radius_m=float(parts.comm_radius), agents=agent_counters(parts, rec),
                        timing={"wall_time_s": time.perf_counter() - self.t_start, "startup_s": self.startup_s,
                                "loop_wall_time_s": wall_loop,
                                "real_time_factor": (t / wall_loop) if wall_loop > 0 else None})
        if sc.target.behaviour != "random_turns" and trial is not None:  # trips: what the router did
            s["target"] = trial.parts.traffic.trip_counters()
        if trial is not None and trial.record.calibration is not None:
            s["belief"] = {"calibration": trial.record.calibration.summary()}
        if trial is not None and trial.custody is not None:
            s["track"] = trial.custody.summary()
        if sc.camera.occlusion or sc.comms.model == "obstacle":
            s["canyon"] = trial.record.canyon_summary() if trial is not None else TrialRecord(0).canyon_summary()
        s["versions"] = versions()
        s["config"] = sc.to_dict()
        return s


__all__ = ["Simulation", "STATUSES", "CHECK_TICKS", "readonly"]
