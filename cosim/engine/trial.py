"""The trial loop: one object that owns a trial's run-time state and runs it tick by tick (the paper's Fig. 2).

A :class:`Trial` is built from the engine's parts (:class:`~cosim.engine.build.TrialParts`) by its
:class:`~cosim.engine.simulation.Simulation` and holds everything the loop changes: the tick, the target's pose,
the last camera frame and the frames of the comms period, the messages, the team's coordination state, the
pending decisions, the stage timers, the interrupt and the deadline, and the record of what happened. The
simulation builds it, steps it and reports; nothing else writes its state.

:meth:`Trial.advance` runs it from event to event, five calls a tick: the UAVs fly and decide at junctions
(:meth:`Trial.plan`, through the trial's :class:`~cosim.engine.decide.Decider`), SUMO moves the target, the
cameras look and the belief backend runs the filters' frame (:meth:`Trial.camera_frame`), the radio and the
fusion rule run a comms tick (:meth:`Trial.comms`), and the observers look (:meth:`Trial.notify`). After each
event tick the trial's :class:`~cosim.engine.mission.Mission` says whether it ends (the search: at the
acquisition), and at ``sim.max_time_s`` with which status. Between two events nothing reads the target's pose,
so SUMO runs the stretch in one call and the UAVs in one kernel call per decision; every tick is still
integrated and decided at the tick it is due. The backend may run the filters and the fusion beside the loop:
the loop syncs it before anything reads a belief (a decision, an observer, the end of a step).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.agents.radio import in_range
from cosim.belief.calibration import Calibration
from cosim.common.errors import ComponentError
from cosim.engine.custody import Custody
from cosim.engine.decide import Decider, PlannerDecider
from cosim.engine.mission import Mission
from cosim.engine.record import TrialRecord
from cosim.engine.state import plan_view, team_plan
from cosim.planning.base import Plan
from cosim.planning.team import TeamState

if TYPE_CHECKING:  # pragma: no cover
    from cosim.agents.camera import CameraFrame
    from cosim.belief.rules import Messages
    from cosim.config.scenario import Scenario
    from cosim.engine.build import TrialParts
    from cosim.planning.base import PlanView
    from cosim.world.network import RoadNetwork

CHECK_TICKS = 1024  # ticks between the periodic checks (trial timeout, free cores; SUMO's route upkeep too)


class Trial:
    """The run-time state of one set-up trial and its loop (module docstring).

    ``face``: the object observers are handed (the :class:`~cosim.engine.simulation.Simulation`); ``parts``: the
    components; ``observers`` called in order; ``mission`` the end condition; ``decider`` who chooses paths;
    ``deadline``: a ``time.perf_counter()`` value past which the trial ends as "timeout" (None: none);
    ``free_cores()``: the cores other processes leave free now (the backend's periodic retune).
    """

    def __init__(self, face: Any, scenario: "Scenario", net: "RoadNetwork", parts: "TrialParts", *,
                 observers: list, mission: Mission, decider: Decider, deadline: float | None = None,
                 free_cores: Callable[[], float] = lambda: float("inf")):
        sc = scenario
        self.face = face
        self.scenario = sc
        self.net = net
        self.parts = parts
        self.U = sc.agents.count
        self.dt = sc.sim.dt
        self.max_ticks = int(round(sc.sim.max_time_s / self.dt))
        self.cam_period, self.comm_period = sc.ticks(sc.camera.rate_hz), sc.ticks(sc.comms.rate_hz)
        self.observers = observers
        self.mission = mission
        self.decider = decider
        #: a planner decider for UAVs at a pause that ask their own planner (Simulation.plan_pending)
        self.planner_decider = decider if isinstance(decider, PlannerDecider) else PlannerDecider()
        self.deadline = deadline
        self.free_cores = free_cores
        self.interrupt = None  #: an Interruptible whose ``requested`` ends the trial at its next event, or None
        self.tick = 0
        self.pose = parts.pose  #: the target's pose at the last event tick
        self.record = TrialRecord(self.U)  #: what happened so far
        if parts.backend.bank is not None and sc.camera.enabled:  # the filters look: their calibration is measured
            self.record.calibration = Calibration(self.U, mission.calibration_stops_at_positive)
        #: the track measures after the acquisition (a track-mode trial), else None
        self.custody = (Custody(self.U, self.cam_period * self.dt, sc.track.loss_s, sc.track.near_m)
                        if mission.measures_custody else None)
        self.frame: "CameraFrame | None" = None  #: the last camera frame
        self.frames: list = []  #: the camera frames since the last comms tick, for rules that use them
        self.messages: "Messages | None" = None  #: the messages of the last comms tick that delivered any
        self.in_footprint = np.zeros(self.U, dtype=bool)  #: the target in each footprint at the last frame
        #: team coordination (planner.team): the plans and poses team mates sent
        self.team_state = TeamState(self.U, sc.planner.team, sc.planner.partition_weight)
        self.timers = [o for o in observers if o.timing]  #: observers that receive the stages' wall times
        self.sim_every = [self.cam_period, self.comm_period, CHECK_TICKS]  #: the periods of the trial's own events
        self.every = self.sim_every + [int(q) for o in observers for q in o.periods(face)]  #: every event period
        parts.traffic.lookahead_s = min(self.sim_every) * self.dt
        self.plan_s = 0.0  #: planning wall time so far (timed runs only)
        self.first: tuple = ()  #: the UAVs whose first leg is still to decide (a pausing decider)
        self.pending: dict[int, "PlanView"] = {}  #: a pausing decider: the views of the UAVs that must decide now
        self.ended: str | None = None  #: the final status the loop ended the trial with (None while it runs)

    # ------------------------------------------------------------ the start
    def start(self) -> None:
        """The first legs: every UAV at its start junction decides (now, or at the first pause of a pausing
        decider, whose first decisions they are)."""
        self.first = tuple(self.parts.team.step(0.0))
        if not self.decider.pauses:
            timers, self.timers = self.timers, []  # start-up: not in the stage times
            for i in self.first:
                self.plan(int(i))
            self.timers = timers
            self.first = ()

    # ------------------------------------------------------------- the loop
    def advance(self, end: int) -> Iterator[tuple[int, ...]]:
        """The loop: event to event until tick ``end`` or the trial's end (:attr:`ended` then holds its status;
        at ``sim.max_time_s`` the mission's). A generator that pauses only for a pausing decider: where UAVs
        must decide (yielding their ids; their views in :attr:`pending`), and after each camera frame (yielding
        ``()``)."""
        p, dt, every = self.parts, self.dt, self.every
        timed = self.stage if self.timers else None
        if self.first:  # the first legs of a pausing decider
            yield from self.decide(self.first)
            self.first = ()
        while self.tick < end:
            nxt = min(min((self.tick // q + 1) * q for q in every), end)
            n = nxt - self.tick
            t0, planned = (time.perf_counter(), self.plan_s) if timed else (0.0, 0.0)
            while self.tick < nxt:  # 1. the UAVs fly; a UAV at a junction decides at that tick
                k, need = p.team.advance(nxt - self.tick, dt)
                self.tick += k
                if len(need):
                    yield from self.decide(need)
            if timed:  # flight without the planning inside it: the stages do not nest
                t0 = timed("flight", t0 + (self.plan_s - planned))
            tick = self.tick
            self.pose = p.traffic.advance(n, upkeep=any(tick % q == 0 for q in self.sim_every))  # 2. the target
            if timed:
                timed("sumo", t0)
            acquired = tick % self.cam_period == 0 and self.camera_frame()  # 3. cameras and filters
            if tick % self.comm_period == 0:  # 4. radio and fusion (also at the tick of an acquisition)
                self.comms()
            self.notify("on_tick")  # 5. the observers
            self.ended = self.mission.end(self, acquired)
            if self.ended is not None:
                return
            if self.decider.pauses and tick % self.cam_period == 0:
                p.backend.sync()
                yield ()  # a camera frame: an external decider's step ends here too
            if self.interrupt is not None and self.interrupt.requested:
                self.ended = "interrupted"
                return
            if tick % CHECK_TICKS == 0:
                if self.deadline is not None and time.perf_counter() > self.deadline:
                    self.ended = "timeout"
                    return
                p.backend.retune(self.free_cores())  # a busy machine: the kernels on this thread
        p.backend.sync()  # the beliefs are current whenever the loop hands back
        if self.tick >= self.max_ticks:
            self.ended = self.mission.at_limit(self)

    def stage(self, name: str, t0: float) -> float:
        """Hand the stage timers the wall time of stage ``name`` since ``t0``; returns now."""
        now = time.perf_counter()
        for o in self.timers:
            o.on_stage(name, now - t0)
        return now

    # ------------------------------------------------------------ decisions
    def decide(self, need) -> Iterator[tuple[int, ...]]:
        """The UAVs ``need`` decide their paths, in id order: a pausing decider first shows their views and waits
        (yielding their ids); a UAV that decided during the pause (:meth:`plan` with its planner) is not asked
        again."""
        if self.decider.pauses:
            self.parts.backend.sync()
            self.pending = {int(i): plan_view(self, int(i)) for i in need}
            yield tuple(self.pending)
            need = tuple(self.pending)  # those still to decide
        for i in need:
            self.plan(int(i))

    def plan(self, i: int, decider: Decider | None = None) -> np.ndarray:
        """UAV ``i`` decides its path now (``decider``: the trial's own by default) and flies it; returns the path.

        The one place a decision is applied: the team's coordination state (the plans team mates made at this
        tick count as received), the decider's path, the UAV's new path, and an error that names who decided."""
        p = self.parts
        p.backend.sync()
        t0 = time.perf_counter() if self.timers else 0.0
        dec = self.decider if decider is None else decider
        team = p.team
        try:
            view = self.pending.pop(i, None)  # (a pausing decider chose from the view it was shown)
            if not dec.pauses:
                self.team_state.before_plan(i, self.tick, team.xy, p.comm_radius, lambda j: team_plan(self, j))
                view = plan_view(self, i)
            path = dec.path(self, i, view)
            if isinstance(path, Plan):  # edges with a speed, a hold point, a time to decide again
                team.set_path(i, path.edges, speed_mps=path.speed_mps, hold_s=path.hold_s, replan_s=path.replan_s,
                              fly_to=path.fly_to, over=path.over, plan=True)
            else:
                team.set_path(i, path)
            self.team_state.planned(i, self.tick)
        except Exception as exc:
            raise ComponentError(f"{dec.who(self, i)} of UAV {i} at t = {self.tick * self.dt:.2f} s: "
                                 f"{type(exc).__name__}: {exc}") from exc
        if self.timers:
            self.plan_s += self.stage("planning", t0) - t0
        self.notify("on_plan", i)
        return path

    # ------------------------------------------------------------ the stages
    def camera_frame(self) -> bool:
        """Every camera draws z; every filter predicts over the frame and is corrected. True at the acquisition."""
        t0 = time.perf_counter() if self.timers else 0.0
        p, t, pose = self.parts, self.tick * self.dt, self.pose
        fr, self.in_footprint, seen = p.cameras.take(t, pose.x, pose.y, pose.edge, p.team.xyz, p.team.yaw,
                                                     enabled=self.scenario.camera.enabled, occlusion=p.occlusion)
        if seen is not None:
            self.record.seen(*seen)
        self.frame, edge = fr, int(pose.edge)
        rec, cal, cus = self.record, self.record.calibration, self.custody
        tracking = cus is not None and cus.t0 is not None  # after the acquisition of a track-mode trial
        bank = p.backend.bank
        if cal is None and not tracking:
            p.backend.frame(fr, lambda pmf: rec.localize(t, pmf, edge))
        else:  # (the frame's masses, truth and readings: the completion may run at the next sync)
            inside, z, cx, cy = self.in_footprint, fr.z, float(pose.x), float(pose.y)

            def done(pmf) -> None:
                rec.localize(t, pmf, edge)
                if cal is not None:
                    cal.add(t, bank.prior_mass, inside, z)
                if tracking and bank is not None:
                    ex, ey, mass = bank.estimates()
                    cus.frame(t, inside, z, ex.copy(), ey.copy(), mass.copy(), cx, cy)

            p.backend.frame(fr, done, (cx, cy, cus.near_m) if tracking else None)
            if tracking and bank is None:  # (no filter: custody without estimates)
                cus.frame(t, inside, z, None, None, None, cx, cy)
        if p.rule.uses_frames:
            self.frames.append(fr)
        hit = self.record.camera(t, fr.z, self.in_footprint)
        if hit and cus is not None:
            cus.start(t)
        if self.timers:
            self.stage("filters", t0)
        self.notify("on_camera", fr)
        return hit

    def comms(self) -> None:
        """The radio delivers each UAV's message; the fusion rule updates the receivers' beliefs."""
        t0 = time.perf_counter() if self.timers else 0.0
        p, t, team = self.parts, self.tick * self.dt, self.team_state
        frames, self.frames = tuple(self.frames), []  # the camera frames of this comms period
        xyz = p.team.xyz.copy()
        plans = [team_plan(self, j) for j in range(self.U)] if team.on and p.backend.bank is not None else None

        def done(res) -> None:
            if p.radio.model == "obstacle":  # link up-time: pairs within the radius whose link holds
                disk = np.triu(in_range(xyz[:, :2], p.comm_radius), 1)
                if disk.any():  # (the radio measures the margins only when a pair is within the radius)
                    self.record.links(int(disk.sum()), int((disk & (p.radio.margin >= 0)).sum()))
            if team.mode != "independent":  # the plans (sequential) and poses (partition) team mates sent
                team.deliver(t, res.delivered, xyz, plans)
            if res.messages is not None:
                self.messages = res.messages
                self.record.fused(res.delivered, res.fused)
                if self.timers:
                    self.stage("fusion", t0)
                self.notify("on_comms", res.messages, res.fused)

        p.backend.comms(t, xyz, frames, None if plans is None else team.outgoing(plans), done)

    def notify(self, hook: str, *args) -> None:
        """The observers' ``hook``, on current beliefs."""
        if self.observers:
            self.parts.backend.sync()
            face = self.face
            for o in self.observers:
                getattr(o, hook)(face, *args)
