"""What a recording shows of a track-mode trial (``sim.mission = "track"``) after the acquisition, read from the
trial's live custody measure (``sim.trial.custody``, :class:`cosim.engine.custody.Custody`) at every camera frame:

- events: the acquisition (when it happens), each **loss** — a custody gap reaching ``track.loss_s``, logged at
  the time the gap began — and its end (custody regained, with the gap's length), and a loss still open when the
  trial ends;
- each UAV's **belief estimate** of the car (the point :mod:`cosim.belief.estimate` computes for the custody
  measure, ``bank.estimates()`` after the frame), a disc in the UAV's colour on the road beside the car;
- the time series ``scalars/custody`` (1 while the car is in some footprint and seen, per frame) and
  ``scalars/estimate_error`` (each estimate's distance to the car, m).

Everything is the custody measure's own frame-by-frame state, so the recording shows what the summary's
``track`` block sums. It only reads; recording changes nothing.
"""

from __future__ import annotations

import numpy as np


class CustodyLog:
    """Logs a track-mode trial's custody to a :class:`cosim.viz.recorder.Recorder`, one camera frame at a time."""

    def __init__(self, recorder):
        self.recorder = recorder
        self.acquired = False  #: the acquisition was logged
        self.in_loss = False  #: the open gap has reached track.loss_s (a loss, logged)

    def frame(self, sim, frame) -> None:
        """After camera frame ``frame`` (the custody measure and the filters' estimates are up to date)."""
        cus = sim.trial.custody
        if cus is None or cus.t0 is None:
            return
        rec, t = self.recorder, float(frame.t)
        if not self.acquired:  # the acquisition's frame: the measures start with the next one
            self.acquired = True
            who = sim.record.captured_by
            rec.log_event(t, f"acquisition by UAV {who} at {t:.2f} s: custody measured from the next frame",
                          "WARN")
            return
        inside = np.asarray(sim.state.in_footprint)
        held = bool(inside.any())
        if not held and not self.in_loss and cus.gap_frames * cus.frame_dt > cus.loss_s:
            self.in_loss = True
            rec.log_event(cus.gap_start, f"loss: the car out of custody from {cus.gap_start:.2f} s (a gap longer "
                                         f"than track.loss_s = {cus.loss_s:g} s)", "ERROR")
        elif held and self.in_loss:
            self.in_loss = False
            who = ", ".join(str(int(i)) for i in np.flatnonzero(inside))
            rec.log_event(t, f"custody regained at {t:.2f} s (UAV {who}) after a loss of {cus.gaps[-1]:.2f} s")
        bank = sim.parts.backend.bank
        if bank is None:  # no filter runs: custody only
            nan = np.full(sim.state.n_uavs, np.nan)
            rec.log_track(t, np.stack([nan, nan], axis=1), held, nan)
            return
        ex, ey, _ = bank.estimates()
        car = sim.state.target
        xy = np.stack([np.asarray(ex, dtype=float), np.asarray(ey, dtype=float)], axis=1)
        rec.log_track(t, xy, held, np.hypot(xy[:, 0] - car.x, xy[:, 1] - car.y))

    def end(self, sim) -> None:
        """The trial ended: a loss still open is logged with the length it reached."""
        cus = sim.trial.custody
        if cus is not None and self.in_loss:
            t = float(sim.state.t)
            self.recorder.log_event(t, f"the trial ended in a loss of {cus.gap_frames * cus.frame_dt:.2f} s (from "
                                       f"{cus.gap_start:.2f} s)", "ERROR")
