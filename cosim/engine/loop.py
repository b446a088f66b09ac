"""The loop of one trial: what happens at each tick, in the order the results depend on (the paper's Fig. 2).

:func:`advance` runs a :class:`~cosim.engine.simulation.Simulation` from event to event, five calls a tick:
the UAVs fly and plan at junctions (:func:`plan`), SUMO moves the target, the cameras look and the belief
backend runs the filters' frame (:func:`camera_frame`), the radio and the fusion rule run a comms tick
(:func:`comms`), and the observers look (:func:`notify`). Between two events nothing reads the target's
pose, so SUMO runs the stretch in one call and the UAVs in one kernel call per plan request; every tick is
still integrated and planned at the tick it is due. The backend may run the filters and the fusion beside
the loop: the loop syncs it before anything reads a belief (a plan, an observer, the end of a step).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Iterable

import numpy as np

from cosim.agents.radio import in_range
from cosim.common.errors import ComponentError
from cosim.engine.state import plan_view, team_plan

if TYPE_CHECKING:  # pragma: no cover
    from cosim.engine.simulation import Simulation

CHECK_TICKS = 1024  # ticks between the periodic checks (trial timeout, free cores; SUMO's route upkeep too)


def pause(sim: "Simulation", need) -> Iterable[tuple[int, ...]]:
    """External mode: show the deciding UAVs' views and wait for their paths."""
    sim.parts.backend.sync()
    sim.pending = {int(i): plan_view(sim, int(i)) for i in need}
    yield tuple(sim.pending)


def advance(sim: "Simulation", end: int):
    """The loop: event to event until tick ``end`` or the trial's end (a generator that pauses only with
    external decisions: where UAVs need a path, and after each camera frame)."""
    p, dt, every = sim.parts, sim.dt, sim._every
    timed = (lambda name, t0: stage(sim, name, t0)) if sim._timers else None
    if sim.external and len(sim._first):  # the first legs
        yield from pause(sim, sim._first)
        for i in sim._first:
            plan(sim, int(i))
        sim._first = ()
    while sim.tick < end:
        nxt = min(min((sim.tick // q + 1) * q for q in every), end)
        n = nxt - sim.tick
        t0, planned = (time.perf_counter(), sim._plan_s) if timed else (0.0, 0.0)
        while sim.tick < nxt:  # 1. the UAVs fly; a UAV at a junction plans at that tick
            k, need = p.team.advance(nxt - sim.tick, dt)
            sim.tick += k
            if sim.external and len(need):
                yield from pause(sim, need)
            for i in need:
                plan(sim, int(i))
        if timed:  # flight without the planning inside it: the stages do not nest
            t0 = timed("flight", t0 + (sim._plan_s - planned))
        tick = sim.tick
        sim.pose = p.traffic.advance(n, upkeep=any(tick % q == 0 for q in sim._sim_every))  # 2. the target
        if timed:
            timed("sumo", t0)
        captured = tick % sim.cam_period == 0 and camera_frame(sim)  # 3. cameras and filters
        if tick % sim.comm_period == 0:  # 4. radio and fusion (also at the tick of an acquisition)
            comms(sim)
        notify(sim, "on_tick")  # 5. the observers
        if captured:
            sim._finish("captured")
            return
        if sim.external and tick % sim.cam_period == 0:
            p.backend.sync()
            yield ()  # a camera frame: an external decider's step ends here too
        if sim._interrupt is not None and sim._interrupt.requested:
            sim._finish("interrupted")
            return
        if tick % CHECK_TICKS == 0:
            if sim._deadline is not None and time.perf_counter() > sim._deadline:
                sim._finish("timeout")
                return
            p.backend.retune(sim.runner.cores.free_cores())  # a busy machine: the kernels on this thread
    p.backend.sync()  # the beliefs are current whenever the loop hands back


def stage(sim: "Simulation", name: str, t0: float) -> float:
    now = time.perf_counter()
    for o in sim._timers:
        o.on_stage(name, now - t0)
    return now

# --------------------------------------------------------------- stages
def plan(sim: "Simulation", i: int) -> None:
    p = sim.parts
    p.backend.sync()
    t0 = time.perf_counter() if sim._timers else 0.0
    team = p.team
    try:
        if sim.external:
            who = "the external decision"
            path = sim.actions.pop(i)
            sim.pending.pop(i, None)
        else:
            who = f"planner {sim.scenario.planner.kind!r}"
            sim.team_state.before_plan(i, sim.tick, team.xy, p.comm_radius, lambda j: team_plan(sim, j))
            path = p.planners[i].plan(plan_view(sim, i))
        team.set_path(i, path)
        sim.team_state.planned(i, sim.tick)
    except Exception as exc:
        raise ComponentError(f"{who} of UAV {i} at t = {sim.tick * sim.dt:.2f} s: "
                             f"{type(exc).__name__}: {exc}") from exc
    if sim._timers:
        sim._plan_s += stage(sim, "planning", t0) - t0
    notify(sim, "on_plan", i)


def camera_frame(sim: "Simulation") -> bool:
    """Every camera draws z; every filter predicts over the frame and is corrected. True at acquisition."""
    t0 = time.perf_counter() if sim._timers else 0.0
    p, t, pose = sim.parts, sim.tick * sim.dt, sim.pose
    fr, sim.in_footprint, seen = p.cameras.take(t, pose.x, pose.y, pose.edge, p.team.xyz, p.team.yaw,
                                                 enabled=sim.scenario.camera.enabled, occlusion=p.occlusion)
    if seen is not None:
        sim.record.seen(*seen)
    sim.frame, edge = fr, int(pose.edge)
    p.backend.frame(fr, lambda pmf: sim.record.localize(t, pmf, edge))
    if p.rule.uses_frames:
        sim.frames.append(fr)
    hit = sim.record.camera(t, fr.z, sim.in_footprint)
    if sim._timers:
        stage(sim, "filters", t0)
    notify(sim, "on_camera", fr)
    return hit


def comms(sim: "Simulation") -> None:
    """The radio delivers each UAV's message; the fusion rule updates the receivers' beliefs."""
    t0 = time.perf_counter() if sim._timers else 0.0
    p, t, team = sim.parts, sim.tick * sim.dt, sim.team_state
    frames, sim.frames = tuple(sim.frames), []  # the camera frames of this comms period
    xyz = p.team.xyz.copy()
    plans = [team_plan(sim, j) for j in range(sim.U)] if team.on and p.backend.bank is not None else None

    def done(res) -> None:
        if p.radio.model == "obstacle":  # link up-time: pairs within the radius whose link holds
            disk = np.triu(in_range(xyz[:, :2], p.comm_radius), 1)
            if disk.any():  # (the radio measures the margins only when a pair is within the radius)
                sim.record.links(int(disk.sum()), int((disk & (p.radio.margin >= 0)).sum()))
        if team.mode != "independent":  # the plans (sequential) and poses (partition) team mates sent
            team.deliver(t, res.delivered, xyz, plans)
        if res.messages is not None:
            sim.messages = res.messages
            sim.record.fused(res.delivered, res.fused)
            if sim._timers:
                stage(sim, "fusion", t0)
            notify(sim, "on_comms", res.messages, res.fused)

    p.backend.comms(t, xyz, frames, None if plans is None else team.outgoing(plans), done)


def notify(sim: "Simulation", hook: str, *args) -> None:
    """The observers' ``hook``, on current beliefs."""
    if sim.observers:
        sim.parts.backend.sync()
        for o in sim.observers:
            getattr(o, hook)(sim, *args)
