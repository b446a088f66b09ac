"""Custody of the car after the first sighting: the track measures of a track-mode trial (docs/method.md,
"Search and track"), the summary's ``track`` block.

From the camera frame after the acquisition to the end of the trial, per frame:

- **custody**: the car is inside at least one UAV's footprint (and seen: with camera occlusion a car hidden from
  every camera is out of custody); also the share of frames with a *true detection* (some UAV reads z = 1 with
  the car in its footprint);
- **gaps**: maximal runs of frames out of custody; a gap longer than ``track.loss_s`` is a **loss** (count, total
  lost time, each one's length, the time from the acquisition to the first loss's start); a gap still open at
  the end counts with the length it reached; the **time to reacquire** of a loss that ended with the car back in
  custody is its length (``reacquire_s``: those losses' lengths; a loss still open at the end has none);
- **localisation error**: the distance (m) from each UAV's belief estimate (:mod:`cosim.belief.estimate`: the
  point on its mode cell at the particles' weighted mean distance along it) to the car, its median and 95th
  percentile per UAV and for the team's best UAV (the least error at each frame);
- **mass near the car**: each UAV's belief mass within ``track.near_m`` (straight line) of the car, mean over the
  frames, per UAV and for the team's best;
- ``custody_1hz``: one character a second after the acquisition, ``1`` if the car was in custody at that
  second's first frame (the report's custody-against-time figure).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class Custody:
    """The track measures of one trial, fed by the frames after the acquisition (module docstring)."""

    def __init__(self, n_uavs: int, frame_dt: float, loss_s: float, near_m: float):
        self.U = int(n_uavs)
        self.frame_dt = float(frame_dt)
        self.loss_s = float(loss_s)
        self.near_m = float(near_m)
        self.t0: float | None = None  #: the acquisition time
        self.frames = 0
        self.in_view = 0
        self.detected = 0
        self.gaps: list[float] = []  #: every closed gap's length, s
        self.gap_frames = 0  #: the open gap's frames so far
        self.gap_start: float | None = None
        self.first_loss: float | None = None  #: time from the acquisition to the first loss's start, s
        self.errors: list[np.ndarray] = []  #: per frame, each UAV's estimate's distance to the car, m
        self.masses: list[np.ndarray] = []  #: per frame, each UAV's mass within near_m of the car
        self.series: list[str] = []

    def start(self, t: float) -> None:
        """The acquisition at ``t``: the measures start with the next frame."""
        self.t0 = float(t)

    def frame(self, t: float, inside: np.ndarray, z: np.ndarray, est_x: np.ndarray, est_y: np.ndarray,
              mass: np.ndarray | None, car_x: float, car_y: float) -> None:
        """One frame after the acquisition: whether the car was in each footprint (and seen), the readings, each
        UAV's estimate and mass near the car (None: no filter runs), and the car."""
        held = bool(inside.any())
        self.frames += 1
        if held:
            self.in_view += 1
            if bool((inside & (z == 1)).any()):
                self.detected += 1
            if self.gap_frames:
                self._close_gap()
        else:
            if not self.gap_frames:
                self.gap_start = t
            self.gap_frames += 1
            if self.first_loss is None and self.gap_frames * self.frame_dt > self.loss_s:
                self.first_loss = self.gap_start - self.t0
        if (t - self.t0) >= len(self.series) - 1e-9:  # the first frame of each second since the acquisition
            self.series.append("1" if held else "0")
        if mass is not None:
            self.errors.append(np.hypot(est_x - car_x, est_y - car_y))
            self.masses.append(np.array(mass, dtype=float))

    def _close_gap(self) -> None:
        self.gaps.append(self.gap_frames * self.frame_dt)
        self.gap_frames = 0
        self.gap_start = None

    def summary(self) -> dict[str, Any]:
        """The summary's ``track`` block."""
        gaps = self.gaps + ([self.gap_frames * self.frame_dt] if self.gap_frames else [])
        losses = [g for g in gaps if g > self.loss_s]
        closed = [g for g in self.gaps if g > self.loss_s]  # (the losses that ended with the car back in view)
        out: dict[str, Any] = {
            "acquired_s": self.t0, "frames": self.frames, "loss_s": self.loss_s, "near_m": self.near_m,
            "custody": self.in_view / self.frames if self.frames else None,
            "detected_share": self.detected / self.frames if self.frames else None,
            "gaps": len(gaps), "losses": len(losses), "lost_s": float(sum(losses)),
            "loss_lengths_s": [float(g) for g in losses], "reacquire_s": [float(g) for g in closed],
            "first_loss_s": self.first_loss,
            "custody_1hz": "".join(self.series)}
        if self.errors:
            err = np.array(self.errors)  # (frames, U)
            best = np.nanmin(np.where(np.isnan(err), np.inf, err), axis=1)
            best = np.where(np.isfinite(best), best, np.nan)
            mass = np.array(self.masses)
            out["error_m"] = {"best": {"median": _q(best, 50), "p95": _q(best, 95)},
                              "per_uav": [{"median": _q(err[:, i], 50), "p95": _q(err[:, i], 95)}
                                          for i in range(err.shape[1])]}
            out["mass_near"] = {"best": float(mass.max(axis=1).mean()),
                                "per_uav": [float(m) for m in mass.mean(axis=0)]}
        else:
            out["error_m"] = out["mass_near"] = None
        return out


def _q(x: np.ndarray, q: float) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else None
