"""Per-configuration samples from a sweep's results store, and how two configurations' trials pair up.

Censoring. A trial that does not acquire the target by ``sim.max_time_s`` is *censored*. In the
samples (:attr:`ConfigData.times`) it counts as a time of ``max_time_s`` (a tie at ">= max time", which is
what a rank test needs: censored trials are slower than every captured one and equal to each other).
Trials that failed or hit the wall-clock ``--trial-timeout`` are left out of the samples (counted);
timed-out trials enter the Kaplan-Meier samples as censored at the simulated time they reached.

Pairing. ``cosim sweep`` gives trial k of every configuration the same target (common random numbers):
:func:`is_paired` says whether a store's trials pair up, :func:`pair_up` pairs two configurations' trials.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.study.store import read_outcomes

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

