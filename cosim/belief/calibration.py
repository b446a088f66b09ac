"""An exact calibration measure for the filters' beliefs (docs/method.md, "Calibration").

At camera frame t, UAV i's filter predicts, before the frame's update, the mass C_t inside its own footprint
(C(S) of eq. 34); the frame then shows whether the car was inside, I_t = 1(car in the footprint and seen). For
a filter whose belief is the true posterior of its own data F_{t−1} (its camera frames and what it heard),
C_t = P(I_t = 1 | F_{t−1}), so D_t = I_t − C_t is a martingale difference, and at any stopping time τ of that
data (a time decided by what the filter has seen and heard) optional stopping gives

    E[Σ_{t ≤ τ} I_t] = E[Σ_{t ≤ τ} C_t],   Var(Σ_{t ≤ τ} (I_t − C_t)) = E[Σ_{t ≤ τ} C_t (1 − C_t)].

So over a configuration's trials, seen S = Σ I_t against predicted P = Σ C_t is an exact test of the belief:
a calibrated filter has S − P within ±1.96 √V, V = Σ C_t (1 − C_t) (:func:`interval`); P / S > 1 is
over-confidence (the belief expects the car where it is not).

The stopping time matters. The acquisition is *not* one of a UAV's data in a search (a false positive does not
end the trial, so frames after one are frames where the simulator knows better than any correct filter), and
summing over every frame up to the acquisition is biased. :class:`Calibration` sums each UAV's frames

- in a search (``stop_at_positive``): up to and including that UAV's own first positive reading (z = 1), a
  stopping time of its own data; a trial that ends earlier (another UAV's acquisition, censoring) ends the sum
  there too (exact with one UAV; with several, the other UAVs' acquisition is a stopping time of what they saw,
  which the UAV has heard only in part: nearly exact);
- in a track-mode trial: over every frame to the fixed end, ``sim.max_time_s`` (exact).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source


@numba.njit(cache=True)
def _add(c, inside, z, stop_at_positive, sums, open_):  # pragma: no cover
    """One frame's terms for every UAV still summing into ``sums`` (rows: predicted, variance, seen, frames; the
    counts in float64, exact below 2**53); closes a UAV after its first positive (``stop_at_positive``). Returns
    whether it closed any."""
    closed = False
    for i in range(c.shape[0]):
        if not open_[i]:
            continue
        ci = c[i]
        sums[0, i] += ci
        sums[1, i] += ci * (1.0 - ci)
        if inside[i]:
            sums[2, i] += 1.0
        sums[3, i] += 1.0
        if stop_at_positive and z[i] == 1:
            open_[i] = False
            closed = True
    return closed


class Calibration:
    """Each UAV's predicted and seen frames with the car in its footprint, summed to a stopping time of its data
    (module docstring)."""

    def __init__(self, n_uavs: int, stop_at_positive: bool):
        self.stop_at_positive = bool(stop_at_positive)
        self._sums = np.zeros((4, n_uavs))  # the four sums below in one block: one kernel argument
        self.predicted = self._sums[0]  #: Σ C_t per UAV
        self.variance = self._sums[1]  #: Σ C_t (1 − C_t) per UAV
        self.seen = self._sums[2]  #: Σ I_t per UAV (whole numbers)
        self.frames = self._sums[3]  #: frames summed per UAV (whole numbers)
        self.open = np.ones(n_uavs, dtype=np.bool_)  #: still summing (not yet stopped)
        self.any_open = True  #: some UAV still sums
        self.stopped_s = [None] * n_uavs  #: the time each UAV's sum stopped (its first positive), or None

    def add(self, t: float, c: np.ndarray, inside: np.ndarray, z: np.ndarray) -> None:
        """A camera frame at ``t``: each UAV's predicted mass ``c`` in its footprint, whether the car was in it (and
        seen), and its reading ``z``."""
        if self.any_open and _add(c, inside, z, self.stop_at_positive, self._sums, self.open):
            for i in np.flatnonzero(~self.open):
                if self.stopped_s[int(i)] is None:
                    self.stopped_s[int(i)] = float(t)
            self.any_open = bool(self.open.any())

    def summary(self) -> dict[str, Any]:
        """The summary's ``belief.calibration``: the team's sums, their ratio and interval, and each UAV's."""
        P, S, V = float(self.predicted.sum()), int(self.seen.sum()), float(self.variance.sum())
        return {"predicted": P, "seen": S, "variance": V, "frames": int(self.frames.sum()),
                "ratio": (P / S) if S > 0 else None,
                "stopping": "first positive" if self.stop_at_positive else "end",
                "per_uav": [{"predicted": float(self.predicted[i]), "seen": int(self.seen[i]),
                             "variance": float(self.variance[i]), "frames": int(self.frames[i]),
                             "stopped_s": self.stopped_s[i]} for i in range(len(self.seen))]}


def interval(predicted: float, seen: float, variance: float, z: float = 1.96) -> dict[str, Any]:
    """The calibration ratio P / S of summed predictions and sightings, with its interval.

    Under calibration S − P has mean 0 and variance V (module docstring), so the ratio's interval is
    P / (S ± z √V), and it contains 1 exactly when |S − P| ≤ z √V. ``z_score`` = (S − P) / √V (negative:
    over-confident). Also the exact Poisson (Garwood) interval of S, as P over it, which is conservative when
    the C_t are small (then V ≈ P)."""
    from scipy.stats import chi2

    sd = math.sqrt(variance) if variance > 0 else 0.0
    lo_s, hi_s = seen - z * sd, seen + z * sd
    out = {"predicted": float(predicted), "seen": float(seen), "variance": float(variance),
           "ratio": predicted / seen if seen > 0 else None,
           "ratio_lo": predicted / hi_s if hi_s > 0 else None,
           "ratio_hi": predicted / lo_s if lo_s > 0 else math.inf,
           "z_score": (seen - predicted) / sd if sd > 0 else None}
    alpha = 2 * (1 - _phi(z))
    g_lo = 0.5 * chi2.ppf(alpha / 2, 2 * seen) if seen > 0 else 0.0
    g_hi = 0.5 * chi2.ppf(1 - alpha / 2, 2 * seen + 2)
    out["poisson_lo"] = predicted / g_hi if g_hi > 0 else None
    out["poisson_hi"] = predicted / g_lo if g_lo > 0 else math.inf
    out["calibrated"] = out["ratio_lo"] is not None and out["ratio_lo"] <= 1.0 <= out["ratio_hi"]
    return out


def _phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the measure's kernel."""
    Calibration(1, True).add(0.0, np.zeros(1), np.zeros(1, dtype=np.bool_), np.zeros(1, dtype=np.int8))
