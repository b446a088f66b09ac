"""Per-configuration samples from a sweep's results store, and how two configurations' trials pair up.

Censoring. A trial that does not acquire the target by ``sim.max_time_s`` is *censored*. In the
samples (:attr:`ConfigData.times`) it counts as a time of ``max_time_s`` (a tie at ">= max time", which is
what a rank test needs: censored trials are slower than every captured one and equal to each other).
Trials that failed or hit the wall-clock ``--trial-timeout`` are left out of the samples (counted);
timed-out trials enter the Kaplan-Meier samples as censored at the simulated time they reached.

Pairing. ``cosim sweep`` gives trial k of every configuration the same target (common random numbers):
:func:`is_paired` says whether a store's trials pair up, :func:`pair_up` pairs two configurations' trials.

Track measures. :func:`load_track` reads what the trials' summaries (the store's ``summary_json``) say beyond the
acquisition: the ``track`` block of track-mode trials (custody, losses, localisation error, mass near the car;
:mod:`cosim.engine.custody`) and the filters' ``belief.calibration`` sums, per configuration
(:class:`TrackData`); :func:`pair_metric` pairs two configurations' trials on one of those measures.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.study.store import ResultsStore, read_outcomes

#: the planner kinds that are random search (cosim.planning.baselines); every other kind plans on a belief
RANDOM_SEARCH = ("random", "random_goal")


@dataclass
class ConfigData:
    """One configuration's trials, as loaded by :func:`load`."""

    name: str
    agents: int | None
    planner: str | None
    horizon: int | None
    comm: float | None  # radius fraction (or metres when comm_unit == "m")
    comm_unit: str  # "frac" or "m"
    unit_s: float  # camera period: the geometric model's "look"
    times: np.ndarray  # captured/censored trials: acquisition time, censored -> max_time_s
    captured: np.ndarray  # bool, same length
    max_time_s: float
    km_times: np.ndarray  # for Kaplan-Meier: all captured/censored/timeout trials
    km_events: np.ndarray
    n_rows: int
    n_failed: int
    n_timeout: int
    trials: np.ndarray = None  # trial index of each entry of ``times``
    lost_trials: np.ndarray = None  # trial indices of the rows that failed or timed out
    master_seeds: tuple = ()  # the master seeds of the rows (one for a sweep's own store)

    @property
    def random(self) -> bool:
        """True for a random-search configuration: planner kind ``random`` or ``random_goal``
        (:data:`RANDOM_SEARCH`); ``eig``, ``mi`` and plug-in planners are not."""
        return self.planner in RANDOM_SEARCH


_NAME_PATTERNS = [(re.compile(r"^A(\d+)D(\d+)P(\d+)$"), "grid"), (re.compile(r"^A(\d+)Rand$"), "rand")]


def config_from_name(name: str) -> dict[str, Any]:
    """The parameters a paper-style name (``A4D100P3``, ``A4Rand``) stands for, for stores without a configs
    table; ``{}`` for any other name."""
    for rx, kind in _NAME_PATTERNS:
        m = rx.match(name)
        if m and kind == "grid":
            return {"agents": int(m[1]), "planner": "mi", "horizon_edges": int(m[3]),
                    "comm_radius_frac": int(m[2]) / 100.0}
        if m:
            return {"agents": int(m[1]), "planner": "random"}
    return {}


def load(db: str | os.PathLike) -> list[ConfigData]:
    """Per-configuration samples from a results store, in the sweep's order."""
    o = read_outcomes(db)
    info = {c["name"]: c for c in o.configs}
    out = []
    for i, name in enumerate(o.names):
        sel = o.config == i
        status = o.status[sel]
        t = o.time_s[sel]
        mx = o.max_time_s[sel]
        st = o.sim_time_s[sel]
        c = info.get(name) or config_from_name(name)
        T = float(np.nanmax(mx)) if np.isfinite(mx).any() else float(c.get("max_time_s") or math.nan)
        cap = status == "captured"
        cens = status == "censored"
        use = cap | cens
        mx_use = np.where(np.isfinite(mx), mx, T)
        times = np.where(cap, t, mx_use)[use]
        tout = status == "timeout"
        km_t = np.concatenate([np.where(cap, t, mx_use)[use], np.nan_to_num(st[tout], nan=0.0)])
        km_e = np.concatenate([cap[use], np.zeros(int(tout.sum()), bool)])
        frac, metres = c.get("comm_radius_frac"), c.get("comm_radius_m")
        rate = c.get("camera_rate_hz")
        out.append(ConfigData(
            name=name, agents=c.get("agents"), planner=c.get("planner"), horizon=c.get("horizon_edges"),
            comm=frac if frac is not None else metres, comm_unit="frac" if frac is not None else "m",
            unit_s=1.0 / rate if rate else 1.0, times=times.astype(float), captured=cap[use], max_time_s=T,
            km_times=km_t, km_events=km_e, n_rows=int(sel.sum()),
            n_failed=int((status == "failed").sum()), n_timeout=int(tout.sum()),
            trials=o.trial[sel][use], lost_trials=o.trial[sel][(status == "failed") | tout],
            master_seeds=tuple(sorted(set(o.master_seed[sel].tolist())))))
    return out


# ---------------------------------------------------------------------- pairing
def is_paired(data: list[ConfigData]) -> bool:
    """True when the configurations' trials pair up: one master seed for all and trial indices that
    name the same targets (the common-random-number design of ``cosim sweep``)."""
    seeds = {s for c in data for s in c.master_seeds}
    return len(seeds) == 1 and -1 not in seeds and all(c.trials is not None and (c.trials >= 0).all() for c in data)


@dataclass
class Pairs:
    """The paired trials of two configurations: ``a[k]`` and ``b[k]`` are trial ``trial[k]`` of each."""

    a: np.ndarray
    b: np.ndarray
    trial: np.ndarray
    dropped: int  # trials that failed or timed out in one configuration or both


def pair_up(a: ConfigData, b: ConfigData) -> Pairs:
    """Trials finished (captured or censored) in both; a trial that failed or timed out in either is dropped
    (and counted)."""
    common, ia, ib = np.intersect1d(a.trials, b.trials, assume_unique=True, return_indices=True)
    every = np.union1d(np.union1d(a.trials, a.lost_trials), np.union1d(b.trials, b.lost_trials))
    return Pairs(a.times[ia], b.times[ib], common, int(every.size - common.size))


# ---------------------------------------------------------------------- track measures
#: the per-trial measures :func:`load_track` reads: name -> the summary's dotted key
TRACK_KEYS = {"acquired_s": "track.acquired_s", "frames": "track.frames", "custody": "track.custody",
              "detected_share": "track.detected_share", "lost_s": "track.lost_s", "losses": "track.losses",
              "gaps": "track.gaps", "first_loss_s": "track.first_loss_s",
              "error_median_m": "track.error_m.best.median", "error_p95_m": "track.error_m.best.p95",
              "mass_near": "track.mass_near.best", "loss_s": "track.loss_s", "near_m": "track.near_m",
              "reacquire_s": "track.reacquire_s"}
#: the measures of TRACK_KEYS that are a trial's mean over a list in its summary (NaN for an empty list)
TRACK_MEANS = ("reacquire_s",)
CALIBRATION_KEYS = ("predicted", "seen", "variance", "frames")


@dataclass
class TrackData:
    """One configuration's track measures and calibration sums, one entry per finished (captured or censored)
    trial, as loaded by :func:`load_track`. A value a trial does not have is NaN: every ``track`` measure of a
    trial without a ``track`` block (a search) or without an acquisition (custody, losses and error are defined
    after it: such a trial has none, rather than zeros), the error and mass of a trial whose
    UAVs run no filter, the calibration sums of a trial whose filters did not look."""

    name: str
    trials: np.ndarray  # trial index of each entry
    has_track: np.ndarray  # bool: the summary has a ``track`` block (a track-mode trial)
    values: dict[str, np.ndarray]  # TRACK_KEYS name -> float per trial (NaN: none; TRACK_MEANS: the list's mean)
    custody_1hz: list[str]  # per trial ("" when not acquired or not a track trial)
    loss_lengths_s: list[np.ndarray]  # per trial: each loss's length, s
    calibration: dict[str, np.ndarray]  # CALIBRATION_KEYS -> float per trial (NaN: no ``belief.calibration``)
    stopping: list[str | None]  # per trial: the calibration's stopping rule ("first positive", "end") or None
    lost_trials: np.ndarray  # trial indices of the rows that failed or timed out
    master_seeds: tuple = ()

    @property
    def acquired(self) -> np.ndarray:
        """bool per trial: a track-mode trial whose car was acquired (it has custody measures)."""
        return self.has_track & np.isfinite(self.values["acquired_s"])

    @property
    def has_calibration(self) -> np.ndarray:
        """bool per trial: the summary has ``belief.calibration``."""
        return np.isfinite(self.calibration["predicted"])


def _dig(d: Any, dotted: str) -> Any:
    for k in dotted.split("."):
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _float(v: Any) -> float:
    return math.nan if v is None or isinstance(v, (dict, list, str)) else float(v)


def _value(v: Any, mean: bool) -> float:
    if mean:
        return float(np.mean(v)) if isinstance(v, list) and v else math.nan
    return _float(v)


def load_track(db: str | os.PathLike) -> list[TrackData]:
    """Per-configuration track measures and calibration sums from the trials' stored summaries, in the sweep's
    order (the order of :func:`load`). Rows are streamed in batches; a summary that mentions neither a ``track``
    block nor a calibration is not parsed."""
    with ResultsStore(db, create=False) as st:
        known = [c["name"] for c in st.configs()]
        acc: dict[str, dict[str, list]] = {}
        for batch in st.iter_rows(["config", "trial", "status", "master_seed", "summary_json"]):
            for cfg, trial, status, master, text in batch:
                a = acc.setdefault(cfg, {"rows": [], "lost": [], "seeds": set()})
                a["seeds"].add(-1 if master is None else int(master))
                if status in ("failed", "timeout"):
                    a["lost"].append(-1 if trial is None else int(trial))
                elif status in ("captured", "censored"):
                    s = json.loads(text) if text and ('"track"' in text or '"calibration"' in text) else {}
                    a["rows"].append((-1 if trial is None else int(trial), s))
    names = [n for n in known if n in acc] + sorted(set(acc) - set(known))
    out = []
    for name in names:
        rows = acc[name]["rows"]
        tracks = [s.get("track") if isinstance(s.get("track"), dict) else None for _, s in rows]
        # a track trial without an acquisition has no custody measures (its zeros, e.g. lost_s, are not measures)
        acq = [t if t is not None and t.get("acquired_s") is not None else None for t in tracks]
        cals = [_dig(s, "belief.calibration") for _, s in rows]
        cals = [c if isinstance(c, dict) else None for c in cals]
        values = {k: np.array([math.nan if t is None else _value(_dig({"track": t}, key), k in TRACK_MEANS)
                               for t in acq]) for k, key in TRACK_KEYS.items()}
        out.append(TrackData(
            name=name, trials=np.array([k for k, _ in rows], dtype=np.int64),
            has_track=np.array([t is not None for t in tracks], dtype=bool), values=values,
            custody_1hz=[str((t or {}).get("custody_1hz") or "") for t in acq],
            loss_lengths_s=[np.asarray((t or {}).get("loss_lengths_s") or [], dtype=float) for t in acq],
            calibration={k: np.array([math.nan if c is None else _float(c.get(k)) for c in cals])
                         for k in CALIBRATION_KEYS},
            stopping=[None if c is None else c.get("stopping") for c in cals],
            lost_trials=np.array(sorted(acc[name]["lost"]), dtype=np.int64),
            master_seeds=tuple(sorted(acc[name]["seeds"]))))
    return out


@dataclass
class MetricPairs:
    """Two configurations' trials paired on one measure: ``a[k]`` and ``b[k]`` are trial ``trial[k]`` of each."""

    a: np.ndarray
    b: np.ndarray
    trial: np.ndarray
    dropped: int  # trials that failed or timed out in one configuration or both
    missing: int  # trials finished in both but without the measure in one or both (e.g. not acquired)


def pair_metric(a: TrackData, b: TrackData, name: str) -> MetricPairs:
    """The trials both configurations finished with a value of the measure ``name`` (a key of
    :data:`TRACK_KEYS`), paired by trial index; the others counted (failed or timed out; without the value)."""
    common, ia, ib = np.intersect1d(a.trials, b.trials, assume_unique=True, return_indices=True)
    every = np.union1d(np.union1d(a.trials, a.lost_trials), np.union1d(b.trials, b.lost_trials))
    va, vb = a.values[name][ia], b.values[name][ib]
    ok = np.isfinite(va) & np.isfinite(vb)
    return MetricPairs(va[ok], vb[ok], common[ok], int(every.size - common.size), int((~ok).sum()))
