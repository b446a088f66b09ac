"""The Rerun recorder as an engine observer: what to log, when, and how much (subsampling, metrics).

``RecorderObserver(rrd="out/trial.rrd")`` (and/or ``spawn=True``) passed to a
:class:`~cosim.engine.simulation.Simulation` records the trial: the map once, then on the scenario's
``viz.*`` periods the target, the UAVs, their footprints and radio links, a subsample of the particles,
each UAV's edge pmf and the scalars (entropy, mass on the target's edge, disagreement Δ), plus paths at
every plan and the events (detections, fusion partners, acquisition); in a track-mode trial also, at every camera
frame after the acquisition, the losses of custody as events, each UAV's belief estimate beside the car and the
custody and estimate-error series (:mod:`cosim.viz.track`). It only reads ``sim.state`` (and the trial's custody
measure) and draws nothing, so recording cannot change a trial. A trial that fails leaves no file that looks
whole.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.belief.fusion import disagreement, entropy
from cosim.engine.observers import Observer
from cosim.viz.colors import subsample_indices
from cosim.viz.recorder import Recorder
from cosim.viz.track import CustodyLog


class RecorderObserver(Observer):
    """Record a trial with Rerun: into ``rrd`` (a file path), to a live viewer (``spawn``) or a running server
    (``connect``: its gRPC url, e.g. :attr:`cosim.viz.viewer.WebViewer.grpc_url`), or a file and a viewer."""

    def __init__(self, rrd: str | None = None, *, spawn: bool = False, connect: str | None = None):
        if rrd is None and not spawn and not connect:
            raise ValueError("RecorderObserver needs rrd, spawn=True or connect (a gRPC url)")
        self.rrd = rrd
        self.spawn = spawn
        self.connect = connect
        self.recorder: Recorder | None = None

    def periods(self, sim) -> list[int]:
        v = sim.scenario.viz
        self._periods = {"tick": sim.scenario.ticks(v.tick_rate_hz), "particles": sim.scenario.ticks(v.particle_rate_hz),
                         "pmf": sim.scenario.ticks(v.pmf_rate_hz)}
        return list(self._periods.values())

    def on_start(self, sim) -> None:
        sc = sim.scenario
        self._partners: dict[int, tuple[int, ...]] = {}
        self._idx = subsample_indices(sc.filter.particles, sc.viz.particle_subsample)
        self.recorder = Recorder(sim.net, n_uavs=sc.agents.count, rrd_path=self.rrd, spawn=self.spawn,
                                 connect=self.connect, canyon=sim.state.visible_road is not None,
                                 track=sim.trial.custody is not None,
                                 recording_id=f"{sc.name}-{sim.seed}-{sim.agent_seed}",
                                 particle_subsample=sc.viz.particle_subsample, uav_altitude_m=sc.agents.altitude_m)
        self.recorder.log_map()
        self._custody = CustodyLog(self.recorder) if sim.trial.custody is not None else None
        self._route_key = None  # (destination, first edge, length) of the target's route when last drawn (trips)
        self._trips = sc.target.behaviour == "trips"
        self._mid = None  # (E, 2) the edges' midpoints: the particles' destinations (filter.motion = destinations)
        if sim.state.buildings is not None:
            self.recorder.log_buildings(sim.state.buildings)

    def on_plan(self, sim, uav: int) -> None:
        self.recorder.log_paths(sim.state.t, uav, sim.state.paths[uav].tolist())

    def on_camera(self, sim, frame) -> None:
        if self._custody is not None:
            self._custody.frame(sim, frame)
        if not frame.z.any():
            return
        inside = sim.state.in_footprint
        for i in np.flatnonzero(frame.z == 1):
            kind = "true positive" if inside[i] else "false positive"
            self.recorder.log_event(frame.t, f"UAV {i}: detection ({kind})", "WARN" if inside[i] else "INFO")

    def on_comms(self, sim, msgs, fused) -> None:
        for i in np.flatnonzero(fused):
            partners = tuple(msgs.senders_of(int(i)).tolist())
            if partners != self._partners.get(int(i)):  # log when the set of partners changes
                self._partners[int(i)] = partners
                self.recorder.log_event(msgs.t, f"UAV {i}: fusing with UAV {', '.join(map(str, partners))}")

    def on_tick(self, sim) -> None:
        st, rec, per = sim.state, self.recorder, self._periods
        tick, t = st.tick, st.t
        if tick % per["tick"] == 0:
            links, m = st.links, st.link_margin_db
            rec.log_tick(t, target_xy=np.array([st.target.x, st.target.y]), target_heading=st.target.heading,
                         uav_xyz=st.uav_xyz.copy(), footprints=st.footprints, links=links,
                         link_margin_db=None if m is None else [m[i, j] for i, j in links])
            if self._trips:  # the route to the destination, drawn again when the target moves on or re-routes
                route, dest = st.target_route, st.target_destination
                key = (dest, int(route[0]) if route.size else -1, int(route.size))
                if key != self._route_key:
                    self._route_key = key
                    rec.log_target_route(t, route, dest)
        parts = st.particles
        if parts is not None and tick % per["particles"] == 0:
            # only the logged subsample is located (the recorder would pick the same particles)
            idx = self._idx
            pos = sim.net.positions(parts.edge[:, idx], parts.s[:, idx])
            dest = None
            if parts.dest is not None:  # destinations: coloured by where each particle is going
                if self._mid is None:
                    net = sim.net
                    self._mid = net.positions(np.arange(net.n_edges), net.length / 2)
                dest = self._mid[parts.dest[:, idx]]
            for u in range(st.n_uavs):
                rec.log_particles(t, u, pos[u], parts.w[u, idx], None if dest is None else dest[u])
        pmf = st.pmf
        if pmf is not None and tick % per["pmf"] == 0:
            for u in range(st.n_uavs):
                rec.log_pmf(t, u, pmf[u])
            rec.log_scalars(t, entropy=entropy(pmf), true_edge_mass=pmf[:, st.target_edge].copy(),
                            disagreement=disagreement(pmf))
            if st.visible_road is not None:
                rec.log_visible_road(t, st.visible_road)

    def on_end(self, sim, summary: dict[str, Any]) -> None:
        if self.recorder is None:
            return
        if self._custody is not None:  # (a track-mode trial logged its acquisition when it happened)
            self._custody.end(sim)
        elif summary["status"] == "captured":
            t = summary["acquisition_time_s"]
            self.recorder.log_event(t, f"acquisition by UAV {summary['captured_by']} at {t:.2f} s", "WARN")
        self.recorder.close()

    def on_abort(self, sim, error: BaseException) -> None:
        if self.recorder is not None:  # a failed trial leaves no recording that looks whole
            self.recorder.abort()
