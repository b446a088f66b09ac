"""The trial's record: what happened (detections, fusions, the acquisition, the urban canyon's counts) and the
summary made from it (the fields of the README's "Summary JSON")."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.engine.state import Event
from cosim.engine.summary import failed_summary, outcome, versions

if TYPE_CHECKING:  # pragma: no cover
    from cosim.engine.simulation import Simulation


class TrialRecord:
    """Counters and events of one trial, per UAV where it applies (all start at zero)."""

    def __init__(self, n_uavs: int):
        self.fusions = np.zeros(n_uavs, dtype=np.int64)
        self.detections = np.zeros(n_uavs, dtype=np.int64)
        self.false_positives = np.zeros(n_uavs, dtype=np.int64)
        self.localized: float | None = None  #: the first frame at which a pmf put half its mass on the target's edge
        self.captured_by: int | None = None
        self.acquisition: float | None = None
        self.events: list[Event] = []
        #: the urban canyon's sums (camera.occlusion, the obstacle radio): road seen and in footprints (m),
        #: camera frames, UAV pairs within the radius and linked, over the comms ticks
        self.canyon = {"visible_m": 0.0, "road_m": 0.0, "frames": 0, "pairs_in_range": 0, "pairs_linked": 0}
        self.visible_now = np.zeros(n_uavs)  #: visible road under each footprint at the last frame (occlusion), m

    def camera(self, t: float, z: np.ndarray, inside: np.ndarray) -> bool:
        """A camera frame's detections ``z`` (truth: ``inside``); True at the acquisition (a true positive)."""
        if not z.any():
            return False
        self.detections += z
        self.false_positives += (z == 1) & ~inside
        for i in np.flatnonzero(z == 1):
            self.events.append(Event(t, "detection" if inside[i] else "false_positive", int(i)))
        hits = np.flatnonzero((z == 1) & inside)
        if not hits.size:
            return False
        self.captured_by = int(hits[0])
        self.acquisition = t
        self.events.append(Event(t, "acquisition", self.captured_by))
        return True

    def localize(self, t: float, pmf: np.ndarray | None, edge: int) -> None:
        """Note the first frame at which some UAV's pmf puts half its mass on the target's edge."""
        if pmf is not None and self.localized is None and any(row[edge] >= 0.5 for row in pmf):  # (U scalars: cheaper
            self.localized = t  # than numpy's gather and max)

    def fused(self, delivered: np.ndarray, fused: np.ndarray) -> None:
        """A comms tick's fusions: a bool per receiver (it fused every message it got), or the rule's own count."""
        if fused.dtype == bool:
            np.add(self.fusions, delivered.sum(axis=0), out=self.fusions, where=fused)
        else:
            self.fusions += fused.astype(np.int64)

    def seen(self, visible_m: np.ndarray, road_m: np.ndarray) -> None:
        """A frame's visible and total road under each footprint (camera occlusion)."""
        self.visible_now[:] = visible_m
        c = self.canyon
        for vis, tot in zip(visible_m.tolist(), road_m.tolist()):  # one UAV after another (the sums' rounding)
            c["visible_m"] += vis
            c["road_m"] += tot
        c["frames"] += len(visible_m)

    def links(self, in_range: int, linked: int) -> None:
        """A comms tick's pairs within the radius, and those whose link held (the obstacle radio)."""
        self.canyon["pairs_in_range"] += in_range
        self.canyon["pairs_linked"] += linked

    def canyon_summary(self) -> dict[str, float | None]:
        c = self.canyon
        return {"visible_road_m_per_frame": c["visible_m"] / max(c["frames"], 1),
                "road_in_footprint_m_per_frame": c["road_m"] / max(c["frames"], 1),
                "visible_share": c["visible_m"] / c["road_m"] if c["road_m"] else None,
                "link_uptime": c["pairs_linked"] / c["pairs_in_range"] if c["pairs_in_range"] else None}


def agent_counters(sim: "Simulation") -> list[dict[str, Any]]:
    """Per-UAV counters of a simulation: distance flown, radio traffic, fusions, detections, filter events."""
    p, rec = sim.parts, sim.record
    team, radio, bank = p.team, p.radio, p.backend.bank
    return [{"id": i, "distance_m": float(team.distance_m[i]), "messages_sent": int(radio.messages_sent[i]),
             "bytes_sent": int(radio.bytes_sent[i]), "messages_lost": int(radio.messages_lost[i]),
             "fusions": int(rec.fusions[i]),
             "detections": int(rec.detections[i]), "false_positives": int(rec.false_positives[i]),
             "resamples": int(bank.resamples[i]) if bank is not None else 0,
             "filter_collapses": int(bank.collapses[i]) if bank is not None else 0}
            for i in range(sim.U)]


def summary(sim: "Simulation") -> dict[str, Any]:
    """The summary of ``sim`` now (set up, running or ended)."""
    sc = sim.scenario
    if sim.status == "failed":
        s = failed_summary(sc, sim.seed, sim.agent_seed, sim.error, time.perf_counter() - sim.t_start)
    else:
        wall_loop = sim.loop_wall_time_s
        t = sim.tick * sim.dt
        rec = sim.record
        s = outcome(sc, sim.seed, sim.agent_seed, status=sim.status, acquisition=rec.acquisition,
                    localized=rec.localized, captured_by=rec.captured_by, t=t, steps=sim.tick,
                    reinsertions=int(sim.parts.traffic.reinsertions), map_size_m=float(sim.net.area_size_m),
                    comm_radius_m=float(sim.parts.comm_radius), agents=agent_counters(sim),
                    timing={"wall_time_s": time.perf_counter() - sim.t_start, "startup_s": sim.startup_s,
                            "loop_wall_time_s": wall_loop,
                            "real_time_factor": (t / wall_loop) if wall_loop > 0 else None})
    if sc.target.behaviour != "random_turns" and sim.parts is not None:  # trips: what the router did
        s["target"] = sim.parts.traffic.trip_counters()
    if sc.camera.occlusion or sc.comms.model == "obstacle":
        s["canyon"] = sim.record.canyon_summary() if sim.record is not None else TrialRecord(0).canyon_summary()
    s["versions"] = versions()
    s["config"] = sc.to_dict()
    return s
