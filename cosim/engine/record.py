"""The trial's record: what happened (detections, fusions, the acquisition, the urban canyon's counts), the
events, and the per-UAV counters of the summary."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.belief.calibration import Calibration

if TYPE_CHECKING:  # pragma: no cover
    from cosim.engine.build import TrialParts


@dataclass(frozen=True)
class Event:
    """Something that happened: ``kind`` is "detection" (a true positive), "false_positive" or "acquisition"."""

    t: float
    kind: str
    uav: int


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
        #: the filters' calibration measure (:class:`cosim.belief.calibration.Calibration`), when filters run and look
        self.calibration: Calibration | None = None

    def camera(self, t: float, z: np.ndarray, inside: np.ndarray) -> bool:
        """A camera frame's detections ``z`` (truth: ``inside``); True at the acquisition (the trial's first true
        positive: a track-mode trial goes on after it)."""
        if not z.any():
            return False
        self.detections += z
        self.false_positives += (z == 1) & ~inside
        for i in np.flatnonzero(z == 1):
            self.events.append(Event(t, "detection" if inside[i] else "false_positive", int(i)))
        if self.acquisition is not None:
            return False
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


def agent_counters(parts: "TrialParts", rec: TrialRecord) -> list[dict[str, Any]]:
    """Per-UAV counters of a trial: distance flown, radio traffic, fusions, detections, filter events."""
    team, radio, bank = parts.team, parts.radio, parts.backend.bank
    return [{"id": i, "distance_m": float(team.distance_m[i]), "messages_sent": int(radio.messages_sent[i]),
             "bytes_sent": int(radio.bytes_sent[i]), "messages_lost": int(radio.messages_lost[i]),
             "fusions": int(rec.fusions[i]),
             "detections": int(rec.detections[i]), "false_positives": int(rec.false_positives[i]),
             "resamples": int(bank.resamples[i]) if bank is not None else 0,
             "filter_collapses": int(bank.collapses[i]) if bank is not None else 0}
            for i in range(len(rec.fusions))]
