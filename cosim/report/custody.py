"""The track measures of a store, per configuration: the custody table, the share of trials in custody against
the time since the acquisition, the loss lengths, the calibration sums, and paired comparisons on a track
measure: every track configuration against a baseline (:func:`baseline_rows`: the group's with ``--baseline
KEY=VALUE``, else the store's first track configuration) and one pair (``cosim report --compare A B --metric
custody|lost_time|losses|reacquire|error``).

Trials without an acquisition. Custody, losses, localisation error and mass near the car are defined after the
acquisition (docs/method.md, "Search and track"); a trial whose team never acquired the car has none of them. The
custody table counts such trials (column ``acquired``) and summarises the others; a paired comparison on a
track measure uses the trials both configurations acquired in and counts the pairs it leaves out. (Scoring a
trial without an acquisition as custody 0 would mix the search into the tracking measure; the search is what
the acquisition-time comparison, ``--metric time``, measures.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.belief.calibration import interval
from cosim.common.errors import UserError
from cosim.report import baseline as bl
from cosim.report.estimators import hl_interval, hodges_lehmann, holm, signed_rank_p
from cosim.report.loading import TRACK_KEYS, TrackData, pair_metric


@dataclass(frozen=True)
class Metric:
    """A per-trial measure ``--compare --metric`` can compare on."""

    name: str  # the --metric value
    field: str  # the TrackData value (a TRACK_KEYS name)
    better: str  # "higher" or "lower"
    unit: str  # "" (a share), "s", "m"
    what: str  # in words

    @property
    def key(self) -> str:
        """The summary's dotted key."""
        return TRACK_KEYS[self.field]


#: the track measures of ``--metric`` (``time``, the acquisition time, is :func:`cosim.report.estimators.compare`)
METRICS = {m.name: m for m in (
    Metric("custody", "custody", "higher", "", "the share of camera frames after the acquisition with the car in "
                                               "custody"),
    Metric("lost_time", "lost_s", "lower", "s", "the total length of the custody gaps longer than track.loss_s"),
    Metric("losses", "losses", "lower", "", "the number of losses (custody gaps longer than track.loss_s)"),
    Metric("reacquire", "reacquire_s", "lower", "s", "the mean time to reacquire of the losses that ended with the "
                                                     "car back in custody"),
    Metric("error", "error_median_m", "lower", "m", "the median distance of the team's best belief estimate to the "
                                                    "car"))}
#: every --metric value
METRIC_NAMES = ("time",) + tuple(METRICS)


def metric(name: str) -> Metric:
    """The track measure ``name`` (a ``--metric`` value other than ``time``); an unknown name is exit 2."""
    try:
        return METRICS[name]
    except KeyError:
        raise UserError(f"unknown metric {name!r}; expected one of {', '.join(METRIC_NAMES)}",
                        key="--metric") from None


def check_metric(db: Any, m: Metric, tracks: list[TrackData]) -> None:
    """Exit 2 naming the summary's key when a configuration in ``tracks`` holds no value of ``m`` (no track-mode
    trial, no acquisition, or no filter for the error)."""
    for td in tracks:
        if not td.has_track.any():
            raise UserError(f"configuration {td.name!r} has no track block in its trials' summaries (--metric "
                            f"{m.name} needs track-mode trials, sim.mission = \"track\")", file=str(db), key=m.key)
        if not np.isfinite(td.values[m.field]).any():
            why = "none of its trials acquired the car" if not td.acquired.any() else "its UAVs run no filter"
            raise UserError(f"configuration {td.name!r} holds no value of it ({why})", file=str(db), key=m.key)


def compare_metric(a: TrackData, b: TrackData, m: Metric, *, B: int = 2000) -> dict[str, Any]:
    """Paired comparison of ``a`` against ``b`` on the measure ``m``, as :func:`cosim.report.estimators.compare`
    does for the acquisition time: both medians, the Hodges-Lehmann shift a − b with a bootstrap 95 % interval,
    and the signed-rank p-values (one-tailed "a better": higher custody, less lost time or error)."""
    pr = pair_metric(a, b, m.field)
    d = pr.a - pr.b
    lo, hi = hl_interval(d, B=B)
    med_b = float(np.median(pr.b)) if pr.b.size else math.nan
    shift = hodges_lehmann(d)
    better = ((signed_rank_p(pr.a, pr.b, "greater") if m.better == "higher" else signed_rank_p(pr.b, pr.a, "greater"))
              if d.size else math.nan)
    return {"a": a.name, "b": b.name, "metric": m.name, "key": m.key, "unit": m.unit, "better": m.better,
            "n": int(d.size), "dropped": pr.dropped, "missing": pr.missing,
            "median_a": float(np.median(pr.a)) if pr.a.size else math.nan, "median_b": med_b,
            "p_a_better": better, "p_two_sided": signed_rank_p(pr.a, pr.b, "two-sided") if d.size else math.nan,
            "hl_shift": shift, "hl_lo": lo, "hl_hi": hi, "shift_of_b_median": shift / med_b if med_b else math.nan}


def _median(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def _quantile(x: np.ndarray, q: float) -> float:
    x = x[np.isfinite(x)]
    return float(np.quantile(x, q)) if x.size else math.nan


def _mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else math.nan


def custody_rows(tracks: list[TrackData]) -> list[dict[str, Any]]:
    """One row per configuration with track-mode trials (the rows of ``custody.csv``): the trial counts, and over
    the trials that acquired the car the median custody (with its quartiles), the median share with a true
    detection, the median lost time, the mean number of losses per trial, the median of each trial's mean time
    to reacquire (over the trials with a loss that ended), the medians of each trial's best error median and
    95th percentile (over the trials with an estimate), and the mean of the best mass near the car."""
    rows = []
    for td in tracks:
        if not td.has_track.any():
            continue
        v, acq = td.values, td.acquired
        rows.append({
            "config": td.name, "trials": int(td.has_track.sum()), "acquired": int(acq.sum()),
            "with_error": int(np.isfinite(v["error_median_m"]).sum()),
            "custody_median": _median(v["custody"]), "custody_q25": _quantile(v["custody"], 0.25),
            "custody_q75": _quantile(v["custody"], 0.75), "detected_median": _median(v["detected_share"]),
            "lost_s_median": _median(v["lost_s"]), "losses_per_trial": _mean(v["losses"]),
            "error_median_m": _median(v["error_median_m"]), "error_p95_m": _median(v["error_p95_m"]),
            "mass_near_mean": _mean(v["mass_near"]), "reacquire_s_median": _median(v["reacquire_s"]),
            "with_reacquire": int(np.isfinite(v["reacquire_s"]).sum()),
            "acquired_s_median": _median(v["acquired_s"]),
            "losses": int(sum(x.size for x in td.loss_lengths_s))})
    return rows


def custody_curve(td: TrackData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The share of trials in custody at each whole second since the acquisition (``custody_1hz``), over the
    trials still running then: ``(seconds, share, running)``; a trial acquired late has a shorter string and
    leaves the count when it ends."""
    strings = [s for s, ok in zip(td.custody_1hz, td.acquired) if ok and s]
    n = max((len(s) for s in strings), default=0)
    held = np.zeros(n)
    running = np.zeros(n, dtype=np.int64)
    for s in strings:
        a = np.frombuffer(s.encode("ascii"), dtype=np.uint8) == ord("1")
        held[:a.size] += a
        running[:a.size] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(running > 0, held / np.maximum(running, 1), np.nan)
    return np.arange(n, dtype=float), share, running


def calibration_rows(tracks: list[TrackData]) -> list[dict[str, Any]]:
    """One row per configuration with calibration sums (the rows of ``calibration.csv``): the predicted and seen
    frames with the car in a UAV's footprint and the variance, summed over its trials, and their ratio with its
    interval and the calibration verdict (:func:`cosim.belief.calibration.interval`); ``stopping``: the rule the
    sums used (one, or several joined with "+")."""
    rows = []
    for td in tracks:
        ok = td.has_calibration
        if not ok.any():
            continue
        c = {k: float(np.sum(x[ok])) for k, x in td.calibration.items()}
        iv = interval(c["predicted"], c["seen"], c["variance"])
        rows.append({"config": td.name, "trials": int(ok.sum()), "frames": int(c["frames"]),
                     "predicted": c["predicted"], "seen": int(c["seen"]), "variance": c["variance"],
                     "ratio": iv["ratio"], "ratio_lo": iv["ratio_lo"], "ratio_hi": iv["ratio_hi"],
                     "z_score": iv["z_score"], "poisson_lo": iv["poisson_lo"], "poisson_hi": iv["poisson_hi"],
                     "calibrated": bool(iv["calibrated"]),
                     "stopping": "+".join(sorted({s for s, o in zip(td.stopping, ok) if o and s}))})
    return rows


def baseline_rows(tracks: list[TrackData], pairs: list[dict[str, Any]], *, B: int = 2000) -> list[dict[str, Any]]:
    """Every track measure of :data:`METRICS` for each pair of ``pairs`` (:func:`baseline_pairs`: ``config``,
    ``baseline`` and the scenario values that describe them), paired on the trials both acquired in
    (:func:`compare_metric`), with Holm's correction of the two-sided p-values over the table's comparisons of
    each measure; a pair with no common trial holding the measure has ``n`` 0 and no test (NaN p)."""
    by = {td.name: td for td in tracks}
    rows = []
    for m in METRICS.values():
        part = [{**pr, **{k: v for k, v in compare_metric(by[pr["config"]], by[pr["baseline"]], m, B=B).items()
                          if k not in ("a", "b")}} for pr in pairs]
        ok = [r for r in part if r["n"] > 0 and math.isfinite(r["p_two_sided"])]
        for r, p in zip(ok, holm(np.array([r["p_two_sided"] for r in ok], dtype=float))):
            r["p_holm"] = float(p)
        for r in part:
            r.setdefault("p_holm", math.nan)
        rows += part
    return rows


def baseline_pairs(tracks: list[TrackData], data: Any = None, scenarios: dict[str, str] | None = None,
                   baseline: str | None = None, across: str | None = None) -> tuple[list[dict[str, Any]], str]:
    """The track configurations each with its baseline (``config``, ``baseline``, ``group`` and with ``baseline``
    the values of its key and of ``across``), and what the baseline is, in words: with ``baseline``
    (``"KEY=VALUE"``) each configuration's group's (:func:`cosim.report.baseline.baseline_pairs` on ``data``'s
    track configurations, described by their ``scenarios``), else the store's first track configuration."""
    names = [td.name for td in tracks if td.has_track.any()]
    if baseline is None:
        if len(names) < 2:
            return [], ""
        return ([{"config": n, "baseline": names[0], "group": "all"} for n in names[1:]],
                f"the store's first track configuration, `{names[0]}`")
    key, value = bl.parse_pair(baseline, "--baseline")
    track = set(names)
    described, varying = bl.describe([c for c in data if c.name in track], scenarios)
    pairs, keys = bl.baseline_pairs(described, varying, key, value)
    return ([{"config": d.data.name, "baseline": b.data.name, "group": bl.label(d.values, keys),
              key: d.values.get(key), **({across: d.values.get(across)} if across else {})} for d, b in pairs],
            f"each group's configuration with `{key} = {value}`")
