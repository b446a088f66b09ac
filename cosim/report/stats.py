"""The paper's §5.2 statistics and Fig. 7/8-style figures from a sweep's results store (``cosim report``).

Censoring. A trial that does not acquire the target by ``sim.max_time_s`` is *censored*. In the
quantiles, box plots and rank tests it counts as a time of ``max_time_s`` (a tie at ">= max time",
which is what a rank test needs: censored trials are slower than every captured one and equal to each
other); the figures say so. The mean is over captured trials only, shown beside the capture rate.
Kaplan-Meier curves use the censoring properly. Trials that failed or hit the wall-clock
``--trial-timeout`` are left out of the samples (counted in the table); timed-out trials enter the
Kaplan-Meier curves as censored at the simulated time they reached.

Tests. For every ordered pair (row i, column j) the one-tailed Wilcoxon rank-sum (Mann-Whitney U)
test of H1: t_i > t_j at 5 % (the paper's Fig. 8), uncorrected as in the paper and with Holm's
correction over the family of all n(n-1) ordered pairs. KS goodness of fit against exponential and
geometric models per configuration, with parameters fitted (censoring-aware MLE) from the same data,
so p-values come from a parametric bootstrap (Lilliefors' idea) rather than the KS table.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.common.errors import UserError

ALPHA = 0.05
BOOTSTRAP = 199  # parametric bootstrap replicates for the KS p-values (p resolution 1/200)
_MAX_GEOM_STEPS = 20000  # the geometric model's time unit is coarsened so max_time / unit stays below this


# ====================================================================== small estimators
def kaplan_meier(times: np.ndarray, events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kaplan-Meier estimate of the survival function S(t) = P(T > t).

    Parameters
    ----------
    times : observed times (event or censoring), shape (n,).
    events : True where the event (acquisition) was observed, False where censored.

    Returns
    -------
    t : the distinct event times, ascending, with 0 prepended.
    s : S just after each of them (s[0] = 1).
    """
    times = np.asarray(times, dtype=float)
    events = np.asarray(events, dtype=bool)
    if times.size == 0:
        return np.array([0.0]), np.array([1.0])
    uniq, inv = np.unique(times, return_inverse=True)
    d = np.bincount(inv, weights=events.astype(float), minlength=uniq.size)  # events at each time
    c = np.bincount(inv, minlength=uniq.size).astype(float)  # everyone leaving the risk set there
    at_risk = times.size - np.concatenate(([0.0], np.cumsum(c)[:-1]))
    keep = d > 0
    factors = 1.0 - d[keep] / at_risk[keep]
    return np.concatenate(([0.0], uniq[keep])), np.concatenate(([1.0], np.cumprod(factors)))


def km_quantile(t: np.ndarray, s: np.ndarray, q: float = 0.5) -> float:
    """Smallest time at which the KM estimate of P(acquired) reaches ``q`` (NaN if never)."""
    idx = np.nonzero(1.0 - s >= q - 1e-12)[0]
    return float(t[idx[0]]) if idx.size else math.nan


def holm(p: np.ndarray) -> np.ndarray:
    """Holm step-down adjusted p-values (family = all entries given; NaN treated as 1)."""
    p = np.asarray(p, dtype=float)
    flat = np.where(np.isfinite(p), p, 1.0).ravel()
    m = flat.size
    if m == 0:
        return p.copy()
    order = np.argsort(flat, kind="stable")
    adj = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * flat[order]))
    out = np.empty(m)
    out[order] = adj
    return out.reshape(p.shape)


class _Sample:
    """A sample prepared for many rank-sum tests: sorted values and tie counts."""

    def __init__(self, x: np.ndarray):
        self.x = np.sort(np.asarray(x, dtype=float))
        self.u, self.c = np.unique(self.x, return_counts=True)
        self.tie = float(np.sum(self.c.astype(float) ** 3 - self.c))


def mwu_greater(a: _Sample, b: _Sample) -> float:
    """p-value of ``scipy.stats.mannwhitneyu(a, b, alternative="greater")``, fast for large samples.

    Normal approximation with tie and continuity correction, exactly scipy's "asymptotic" method;
    small samples (either n <= 8, where scipy may use the exact distribution) go to scipy itself.
    """
    n1, n2 = a.x.size, b.x.size
    if n1 <= 8 or n2 <= 8:
        from scipy.stats import mannwhitneyu

        return float(mannwhitneyu(a.x, b.x, alternative="greater").pvalue)
    U = 0.5 * float(np.searchsorted(b.x, a.x, "left").sum() + np.searchsorted(b.x, a.x, "right").sum())
    _, ia, ib = np.intersect1d(a.u, b.u, assume_unique=True, return_indices=True)
    ca, cb = a.c[ia].astype(float), b.c[ib].astype(float)
    tie = a.tie + b.tie + float(np.sum((ca + cb) ** 3 - ca ** 3 - cb ** 3))
    n = n1 + n2
    var = n1 * n2 / 12.0 * ((n + 1) - tie / (n * (n - 1)))
    if var <= 0:
        return 1.0  # every value tied: no evidence either way
    z = (U - n1 * n2 / 2.0 - 0.5) / math.sqrt(var)
    return float(0.5 * math.erfc(z / math.sqrt(2.0)))


def wilcoxon_matrix(samples: list[np.ndarray]) -> np.ndarray:
    """p[i, j] of the one-tailed rank-sum test H1: t_i > t_j (``mannwhitneyu(alternative="greater")``).

    The diagonal and pairs with an empty sample are NaN.
    """
    prepared = [_Sample(s) for s in samples]
    n = len(samples)
    p = np.full((n, n), np.nan)
    for i in range(n):
        for j in range(n):
            if i == j or prepared[i].x.size == 0 or prepared[j].x.size == 0:
                continue
            if prepared[i].u.size == 1 and prepared[j].u.size == 1 and prepared[i].u[0] == prepared[j].u[0]:
                p[i, j] = 1.0  # all tied (e.g. everything censored): no evidence either way
                continue
            p[i, j] = mwu_greater(prepared[i], prepared[j])
    return p


# ---------------------------------------------------------------------- KS goodness of fit
def _ks_exp(x_sorted: np.ndarray, d: np.ndarray, n: int, lam: np.ndarray, T: float) -> np.ndarray:
    """KS distance on [0, T) between the ECDF and Exp(lam); rows of x_sorted are samples, inf = censored."""
    ranks = np.arange(1, n + 1)
    F = 1.0 - np.exp(-lam[:, None] * x_sorted)  # inf -> 1 (masked below)
    valid = np.isfinite(x_sorted)
    up = np.where(valid, ranks / n - F, 0.0)
    down = np.where(valid, F - (ranks - 1) / n, 0.0)
    end = np.abs(d / n - (1.0 - np.exp(-lam * T))) if math.isfinite(T) else np.zeros_like(lam)
    return np.maximum(np.maximum(up.max(axis=1), down.max(axis=1)), end)


def ks_exponential(times: np.ndarray, captured: np.ndarray, T: float, *, rng: np.random.Generator,
                   B: int = BOOTSTRAP) -> dict[str, float]:
    """KS test of an exponential model with its rate fitted from the data (censored at ``T``).

    MLE under type-I censoring: rate = captured / sum(min(t, T)). The p-value is a parametric
    bootstrap: B samples from the fitted model, censored at T, refitted, their KS distances compared.
    """
    times = np.asarray(times, float)
    captured = np.asarray(captured, bool)
    n, d = times.size, int(captured.sum())
    if d < 2:
        return {"rate": math.nan, "D": math.nan, "p": math.nan}
    lam = d / float(np.where(captured, times, T).sum())
    x = np.sort(np.where(captured, times, np.inf))
    D = float(_ks_exp(x[None, :], np.array([d]), n, np.array([lam]), T)[0])
    sim = rng.exponential(1.0 / lam, size=(B, n))
    cap = sim < T
    db = cap.sum(axis=1)
    lam_b = db / np.where(cap, sim, T).sum(axis=1)
    xb = np.sort(np.where(cap, sim, np.inf), axis=1)
    ok = db > 0
    Db = _ks_exp(xb[ok], db[ok], n, lam_b[ok], T)
    p = (1 + np.count_nonzero(Db >= D - 1e-12)) / (ok.sum() + 1)
    return {"rate": lam, "D": D, "p": float(p)}


def _ks_geom(counts: np.ndarray, n: int, p: np.ndarray, K: int) -> np.ndarray:
    """KS distance over k = 1..K between the ECDF of counts (rows: bincount over 0..K) and Geom(p)."""
    Fn = np.cumsum(counts, axis=1)[:, 1:] / n
    k = np.arange(1, K + 1)
    F = 1.0 - (1.0 - p[:, None]) ** k[None, :]
    return np.abs(Fn - F).max(axis=1)


def ks_geometric(times: np.ndarray, captured: np.ndarray, T: float, unit_s: float, *,
                 rng: np.random.Generator, B: int = BOOTSTRAP) -> dict[str, float]:
    """KS test of a geometric model: the number of looks (periods of ``unit_s``) until acquisition.

    k = ceil(t / unit) >= 1 for captured trials; censored trials survived K = ceil(T / unit) looks.
    MLE p = captured / (sum k + censored * K); p-value by parametric bootstrap as for the exponential.
    """
    times = np.asarray(times, float)
    captured = np.asarray(captured, bool)
    n, d = times.size, int(captured.sum())
    if d < 2 or not math.isfinite(T):
        return {"p_look": math.nan, "unit_s": unit_s, "D": math.nan, "p": math.nan}
    unit_s = max(unit_s, T / _MAX_GEOM_STEPS)
    K = max(1, int(math.ceil(T / unit_s - 1e-9)))
    k = np.clip(np.ceil(times[captured] / unit_s - 1e-9).astype(np.int64), 1, K)
    q = d / float(k.sum() + (n - d) * K)
    counts = np.bincount(k, minlength=K + 1)[None, : K + 1]
    D = float(_ks_geom(counts, n, np.array([q]), K)[0])
    kb = rng.geometric(q, size=(B, n))  # support 1, 2, ...
    cap = kb <= K
    db = cap.sum(axis=1)
    qb = db / np.where(cap, kb, K).sum(axis=1)
    flat = np.where(cap, kb, 0) + (K + 1) * np.arange(B)[:, None]
    cb = np.bincount(flat.ravel(), minlength=B * (K + 1)).reshape(B, K + 1)
    cb[:, 0] = 0  # censored entries were parked at 0
    ok = db > 0
    Db = _ks_geom(cb[ok], n, qb[ok], K)
    p = (1 + np.count_nonzero(Db >= D - 1e-12)) / (ok.sum() + 1)
    return {"p_look": q, "unit_s": unit_s, "D": D, "p": float(p)}


# ====================================================================== data
@dataclass
class ConfigData:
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
        return bool(self.planner) and self.planner != "mi"


_NAME_PATTERNS = [(re.compile(r"^A(\d+)D(\d+)P(\d+)$"), "grid"), (re.compile(r"^A(\d+)Rand$"), "rand")]


def _from_name(name: str) -> dict[str, Any]:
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
    from cosim.study.store import read_outcomes

    o = read_outcomes(db)
    info = {c["name"]: c for c in o.configs}
    out = []
    for i, name in enumerate(o.names):
        sel = o.config == i
        status = o.status[sel]
        t = o.time_s[sel]
        mx = o.max_time_s[sel]
        st = o.sim_time_s[sel]
        c = info.get(name) or _from_name(name)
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


# ====================================================================== paired comparisons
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


def signed_rank_p(x: np.ndarray, y: np.ndarray, alternative: str = "greater") -> float:
    """``scipy.stats.wilcoxon(x, y, alternative=...)`` on the paired differences, zero differences
    dropped (Wilcoxon's convention; two censored trials are a zero); 1.0 when every pair ties."""
    from scipy.stats import wilcoxon

    d = np.asarray(x, float) - np.asarray(y, float)
    if not np.any(d != 0):
        return 1.0
    return float(wilcoxon(x, y, zero_method="wilcox", alternative=alternative).pvalue)


def hodges_lehmann(d: np.ndarray) -> float:
    """The Hodges-Lehmann estimate of a paired shift: the median of the Walsh averages (d_i + d_j) / 2, i <= j."""
    d = np.asarray(d, dtype=float)
    if d.size == 0:
        return math.nan
    i, j = np.triu_indices(d.size)
    return float(np.median((d[i] + d[j]) / 2.0))


def hl_interval(d: np.ndarray, *, level: float = 0.95, B: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of :func:`hodges_lehmann` (pairs resampled with replacement)."""
    d = np.asarray(d, dtype=float)
    n = d.size
    if n == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    i, j = np.triu_indices(n)
    est = np.empty(B)
    for b in range(B):
        x = d[rng.integers(0, n, n)]
        est[b] = np.median((x[i] + x[j]) / 2.0)
    lo, hi = np.quantile(est, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def compare(a: ConfigData, b: ConfigData, *, B: int = 2000) -> dict[str, Any]:
    """Paired comparison of ``a`` against ``b``: medians, the signed-rank p-values and the HL shift a − b
    (negative: ``a`` is faster) with a bootstrap 95 % interval."""
    pr = pair_up(a, b)
    d = pr.a - pr.b
    lo, hi = hl_interval(d, B=B)
    med_b = float(np.median(pr.b)) if pr.b.size else math.nan
    shift = hodges_lehmann(d)
    return {"a": a.name, "b": b.name, "n": int(d.size), "dropped": pr.dropped,
            "median_a_s": float(np.median(pr.a)) if pr.a.size else math.nan, "median_b_s": med_b,
            "p_a_faster": signed_rank_p(pr.b, pr.a, "greater") if d.size else math.nan,
            "p_two_sided": signed_rank_p(pr.a, pr.b, "two-sided") if d.size else math.nan,
            "hl_shift_s": shift, "hl_lo_s": lo, "hl_hi_s": hi,
            "shift_of_b_median": shift / med_b if med_b else math.nan}


def signed_rank_matrix(data: list[ConfigData]) -> np.ndarray:
    """p[i, j] of the one-tailed signed-rank test on the paired trials, H1: t_i > t_j (the paired Fig. 8)."""
    n = len(data)
    p = np.full((n, n), np.nan)
    pairs = {}
    for i in range(n):
        for j in range(i + 1, n):
            pairs[i, j] = pair_up(data[i], data[j])
    for (i, j), pr in pairs.items():
        if pr.a.size == 0:
            continue
        p[i, j] = signed_rank_p(pr.a, pr.b, "greater")
        p[j, i] = signed_rank_p(pr.b, pr.a, "greater")
    return p


def summary_rows(data: list[ConfigData]) -> list[dict[str, Any]]:
    rows = []
    for c in data:
        n = c.times.size
        q = np.quantile(c.times, [0.25, 0.5, 0.75]) if n else np.full(3, np.nan)
        cap_t = c.times[c.captured]
        t_km, s_km = kaplan_meier(c.km_times, c.km_events)
        rows.append({"config": c.name, "rows": c.n_rows, "n": n, "captured": int(c.captured.sum()),
                     "capture_rate": (c.captured.sum() / n) if n else math.nan,
                     "mean_captured_s": float(cap_t.mean()) if cap_t.size else math.nan,
                     "q25_s": q[0], "median_s": q[1], "q75_s": q[2],
                     "km_median_s": km_quantile(t_km, s_km, 0.5), "max_time_s": c.max_time_s,
                     "failed": c.n_failed, "timeout": c.n_timeout})
    return rows


# ====================================================================== figures
def _comm_label(c: ConfigData) -> str:
    if c.comm is None:
        return "?"
    return f"{100 * c.comm:g} %" if c.comm_unit == "frac" else f"{c.comm:g} m"


def _groups(data: list[ConfigData]) -> list[tuple[str, list[ConfigData]]]:
    if all(c.agents is not None for c in data):
        sizes = sorted({c.agents for c in data})
        return [(f"{a} agents", [c for c in data if c.agents == a]) for a in sizes]
    return [("all configurations", data)]


def _save(fig, out: Path, stem: str) -> list[Path]:
    from cosim.common.atomic import temp_path

    paths = []
    for ext in ("png", "svg"):
        p = out / f"{stem}.{ext}"
        with temp_path(p) as tmp:
            fig.savefig(tmp, format=ext, dpi=120, bbox_inches="tight", pad_inches=0.1)  # captions never clipped
        paths.append(p)
    return paths


def plot_boxes(data: list[ConfigData], out: Path) -> list[Path]:
    """Fig. 7-style box plots: a panel per team size, x = planning horizon (R = random), colour = comm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    groups = _groups(data)
    structured = all(c.agents is not None and (c.random or c.horizon is not None) for c in data)
    comms = sorted({c.comm for c in data if not c.random and c.comm is not None})
    palette = ["tab:blue", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive"]
    colour = {v: palette[i % len(palette)] for i, v in enumerate(comms)}
    fig, axes = plt.subplots(1, len(groups), figsize=(max(5.0, 4.2 * len(groups)), 4.4), sharey=True,
                             squeeze=False)
    T = max((c.max_time_s for c in data if math.isfinite(c.max_time_s)), default=math.nan)
    for ax, (title, cs) in zip(axes[0], groups):
        pos, boxes, cols, ticks, labels = [], [], [], [], []
        x = 0.0
        if structured:
            horizons = sorted({c.horizon for c in cs if not c.random})
            clusters = [(str(h), [c for c in cs if not c.random and c.horizon == h]) for h in horizons]
            rand = [c for c in cs if c.random]
            if rand:
                clusters.append(("R", rand))
            for label, members in clusters:
                members = sorted(members, key=lambda c: (c.comm is None, c.comm or 0))
                w = 0.8 / max(1, len(members))
                for i, c in enumerate(members):
                    pos.append(x + (i - (len(members) - 1) / 2) * w)
                    boxes.append(c)
                    cols.append("gold" if c.random else colour.get(c.comm, "tab:gray"))
                ticks.append(x)
                labels.append(label)
                x += 1.0
            width = 0.8 / max(1, max((len(m) for _, m in clusters), default=1)) * 0.9
        else:
            for c in cs:
                pos.append(x)
                boxes.append(c)
                cols.append("tab:blue")
                ticks.append(x)
                labels.append(c.name)
                x += 1.0
            width = 0.6
        keep = [i for i, c in enumerate(boxes) if c.times.size]
        if keep:
            bp = ax.boxplot([boxes[i].times for i in keep], positions=[pos[i] for i in keep], widths=width,
                            whis=(0, 100), patch_artist=True, manage_ticks=False,
                            medianprops={"color": "black"})
            for patch, i in zip(bp["boxes"], keep):
                patch.set_facecolor(cols[i])
                patch.set_alpha(0.8)
            for i in keep:
                c = boxes[i]
                ax.annotate(f"{100 * c.captured.mean():.0f}%", (pos[i], 1.0), xycoords=("data", "axes fraction"),
                            ha="center", va="bottom", fontsize=6, rotation=90 if len(keep) > 8 else 0)
        if math.isfinite(T) and any((~c.captured).any() for c in cs):  # the limit, where censored trials sit
            ax.axhline(T, color="0.4", lw=0.8, ls="--")
        ax.set_xticks(ticks)
        ax.set_xticklabels(labels, rotation=0 if structured else 90)
        ax.set_title(title, pad=24)
        ax.set_xlabel("planning horizon P (edges); R = random search" if structured else "configuration")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("time to acquisition (s)")
    handles = [Patch(facecolor=colour[v], label=f"comm {_comm_label(next(c for c in data if c.comm == v))}")
               for v in comms] if structured else []
    if structured and any(c.random for c in data):
        handles.append(Patch(facecolor="gold", label="random search"))
    if handles:
        fig.legend(handles=handles, loc="upper right", fontsize=8, frameon=False, bbox_to_anchor=(1.0, 1.0),
                   ncol=len(handles))
    note = ("boxes: 0.25/0.5/0.75 quantiles, whiskers: range; "
            f"censored trials counted at max_time_s = {T:g} s (dashed line); % above a box = capture rate"
            f" ({sum(int((~c.captured).sum()) for c in data)} censored)")
    fig.text(0.01, 0.01, note, fontsize=7, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.04, 1, 0.94))
    try:
        return _save(fig, out, "fig7_boxes")
    finally:
        plt.close(fig)


def plot_km(data: list[ConfigData], out: Path) -> list[Path]:
    """Kaplan-Meier curves of P(not yet acquired at t), a panel per team size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _groups(data)
    fig, axes = plt.subplots(1, len(groups), figsize=(max(5.0, 4.2 * len(groups)), 4.0), sharey=True,
                             squeeze=False)
    for ax, (title, cs) in zip(axes[0], groups):
        cmap = plt.get_cmap("viridis", max(2, len(cs)))
        for i, c in enumerate(cs):
            t, s = kaplan_meier(c.km_times, c.km_events)
            end = max(float(c.km_times.max()) if c.km_times.size else 0.0, float(t[-1]))
            # random search: black dashed and a little heavier (a pale viridis yellow vanished on white)
            ls, colour, lw = ("--", "black", 1.4) if c.random else ("-", cmap(i), 1.0)
            ax.step(np.append(t, end), np.append(s, s[-1]), where="post", lw=lw, ls=ls, color=colour,
                    label=c.name)
        ax.set_title(title)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        # curves fall from 1 towards 0: the upper right is where they are not, once they have started
        ax.legend(fontsize=6, ncol=2 if len(cs) > 6 else 1, frameon=True, framealpha=0.85, loc="upper right")
    axes[0][0].set_ylabel("P(target not yet acquired)")
    fig.text(0.01, 0.01, "Kaplan-Meier estimate; trials not captured by max_time_s (or timed out) are "
                         "right-censored; dashed = random search", fontsize=7, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    try:
        return _save(fig, out, "km")
    finally:
        plt.close(fig)


def plot_matrix(names: list[str], reject: np.ndarray, out: Path, stem: str, title: str) -> list[Path]:
    """Fig. 8-style matrix: open circle where H1 (row slower than column) is accepted, a dot elsewhere."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(names)
    size = max(4.0, 0.26 * n + 1.8)
    fig, ax = plt.subplots(figsize=(size, size))
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    off = ii != jj
    yes = off & reject
    no = off & ~reject
    ax.scatter(jj[yes], ii[yes], s=40, facecolors="none", edgecolors="black", linewidths=0.9, marker="o")
    ax.scatter(jj[no], ii[no], s=3, color="black", marker="o")
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(n - 0.5, -0.5)
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    ax.set_xticklabels(names, rotation=90, fontsize=7)
    ax.set_yticklabels(names, fontsize=7)
    ax.xaxis.tick_top()
    ax.set_aspect("equal")
    fig.text(0.01, 0.005, title, fontsize=7, ha="left", va="bottom")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    try:
        return _save(fig, out, stem)
    finally:
        plt.close(fig)


# ====================================================================== report
def _fmt(v: Any, nd: int = 1) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.{nd}f}"
    return str(v)


def _write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    from cosim.common.atomic import write_text

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    write_text(path, buf.getvalue())


def report(db: str | os.PathLike, out: str | os.PathLike, *, bootstrap: int = BOOTSTRAP,
           test: str = "auto") -> dict[str, Any]:
    """Write every table and figure of the report into ``out``; returns what was computed.

    ``test``: ``"auto"`` (the signed-rank test on the paired trials when the store's trials pair up,
    :func:`is_paired`; the rank-sum test otherwise), ``"signed-rank"`` or ``"rank-sum"``.
    """
    from cosim.common.atomic import prepare_parent, write_text

    out = Path(out)
    data = load(db)
    if not data or all(c.times.size == 0 for c in data):
        raise UserError("no finished trials (captured or censored) in this store", file=str(db))
    prepare_parent(out / "report.md", key="--out")  # only now: a failed report leaves no empty folder
    names = [c.name for c in data]
    n = len(data)

    # ---- per-configuration table
    summ = summary_rows(data)
    cols = list(summ[0])
    _write_csv(out / "summary.csv", cols, [[r[c] for c in cols] for r in summ])

    # ---- rank tests: paired (signed-rank) when the trials pair up, else rank-sum; rank-sum stays available
    samples = [c.times for c in data]
    if test not in ("auto", "signed-rank", "rank-sum"):
        raise UserError(f"unknown test {test!r}; expected auto, signed-rank or rank-sum", key="--test")
    paired = is_paired(data) if test == "auto" else test == "signed-rank"
    p_ranksum = wilcoxon_matrix(samples)
    p = signed_rank_matrix(data) if paired else p_ranksum
    test_name = ("one-tailed Wilcoxon signed-rank test on the paired trials" if paired
                 else "one-tailed Wilcoxon rank-sum test")
    if paired:
        _write_csv(out / "ranksum_pairs.csv", ["row", "column", "p"],
                   [[names[i], names[j], p_ranksum[i, j]] for i in range(n) for j in range(n) if i != j])
    off = ~np.eye(n, dtype=bool)
    p_holm = np.full_like(p, np.nan)
    p_holm[off] = holm(p[off])
    rej = np.nan_to_num(p, nan=1.0) < ALPHA
    rej_holm = np.nan_to_num(p_holm, nan=1.0) < ALPHA
    rej[~off] = rej_holm[~off] = False
    _write_csv(out / "wilcoxon_pairs.csv", ["row", "column", "p", "reject", "p_holm", "reject_holm"],
               [[names[i], names[j], p[i, j], int(rej[i, j]), p_holm[i, j], int(rej_holm[i, j])]
                for i in range(n) for j in range(n) if i != j])
    for stem, r in (("wilcoxon_matrix", rej), ("wilcoxon_matrix_holm", rej_holm)):
        _write_csv(out / f"{stem}.csv", ["row \\ column"] + names,
                   [[names[i]] + ["" if i == j else ("o" if r[i, j] else ".") for j in range(n)]
                    for i in range(n)])

    # ---- KS goodness of fit
    ks = []
    for c in data:
        seed = int.from_bytes(hashlib.sha256(c.name.encode()).digest()[:8], "little")
        rng = np.random.default_rng(np.random.SeedSequence([2017, seed]))
        e = ks_exponential(c.times, c.captured, c.max_time_s, rng=rng, B=bootstrap)
        g = ks_geometric(c.times, c.captured, c.max_time_s, c.unit_s, rng=rng, B=bootstrap)
        ks.append({"config": c.name, "n": int(c.times.size), "captured": int(c.captured.sum()),
                   "exp_rate_per_s": e["rate"], "exp_D": e["D"], "exp_p": e["p"],
                   "exp_reject": int(e["p"] < ALPHA) if math.isfinite(e["p"]) else "",
                   "geom_unit_s": g["unit_s"], "geom_p_per_look": g["p_look"], "geom_D": g["D"], "geom_p": g["p"],
                   "geom_reject": int(g["p"] < ALPHA) if math.isfinite(g["p"]) else ""})
    kcols = list(ks[0])
    _write_csv(out / "ks.csv", kcols, [[r[c] for c in kcols] for r in ks])

    # ---- figures
    figs = plot_boxes(data, out) + plot_km(data, out)
    figs += plot_matrix(names, rej, out, "fig8_wilcoxon",
                        f"o: H1 t_row > t_col accepted ({'paired signed-rank' if paired else 'one-tailed rank-sum'}, "
                        "5 %, uncorrected); . : not rejected")
    figs += plot_matrix(names, rej_holm, out, "fig8_wilcoxon_holm",
                        f"as Fig. 8 with Holm's correction over {n * (n - 1)} ordered pairs")

    # ---- report.md
    from cosim.study.store import ResultsStore

    with ResultsStore(db, create=False) as st:
        meta = st.meta()
    T = max((c.max_time_s for c in data if math.isfinite(c.max_time_s)), default=math.nan)
    lines = [f"# Sweep report: {meta.get('sweep_name', Path(db).stem)}", ""]
    lines += [f"Store `{db}`: {sum(c.n_rows for c in data)} rows, {n} configurations"
              + (f", master seed {meta['master_seed']}" if "master_seed" in meta else "")
              + (f", sweep file `{meta['sweep_file']}`" if "sweep_file" in meta else "") + ".", ""]
    lines += ["Times are seconds of simulated time to acquisition. Censored trials (no acquisition by "
              f"`sim.max_time_s` = {T:g} s) count as `max_time_s` in the quantiles, box plots and rank tests "
              "(ties at >= max time); a quantile marked `>=` lies on censored trials. The mean is over "
              "captured trials only. Failed and wall-clock-timed-out trials are excluded from the samples.", ""]
    lines += ["## Per configuration (`summary.csv`)", "",
              "| config | n | capture rate | mean (captured) | q25 | median | q75 | KM median | failed | timeout |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def qfmt(v, T_c):
        if not math.isfinite(v):
            return ""
        return (">= " if math.isfinite(T_c) and v >= T_c - 1e-9 else "") + f"{v:.1f}"

    for r in summ:
        lines.append(f"| {r['config']} | {r['n']} | {_fmt(100 * r['capture_rate'], 0)} % | "
                     f"{_fmt(r['mean_captured_s'])} | {qfmt(r['q25_s'], r['max_time_s'])} | "
                     f"{qfmt(r['median_s'], r['max_time_s'])} | {qfmt(r['q75_s'], r['max_time_s'])} | "
                     f"{_fmt(r['km_median_s'])} | {r['failed']} | {r['timeout']} |")
    lines += ["", "## Figures", "",
              "* `fig7_boxes.png` / `.svg` — Fig. 7 style: a panel per team size, x = planning horizon "
              "(R = random search), colour = communication distance; boxes at the 0.25/0.5/0.75 quantiles, "
              "whiskers at the range.",
              "* `km.png` / `.svg` — Kaplan-Meier curves of the time to acquisition (censoring handled properly).",
              f"* `fig8_wilcoxon.png` — Fig. 8 style: at (row i, column j) an open circle when the {test_name} "
              "accepts H1: t_i > t_j at 5 % (column j is significantly faster), "
              "a dot otherwise. `fig8_wilcoxon_holm.png` is the same with Holm's correction.", "",
              "![Fig. 7](fig7_boxes.png)", "", "![Kaplan-Meier](km.png)", "", "![Fig. 8](fig8_wilcoxon.png)", ""]
    how = ("`scipy.stats.wilcoxon(alternative=\"greater\")` on the trials both configurations finished, "
           "paired by trial index (common random numbers); zero differences dropped" if paired else
           "`scipy.stats.mannwhitneyu(alternative=\"greater\")`")
    lines += ["## Rank tests (`wilcoxon_pairs.csv`, `wilcoxon_matrix*.csv`)", "",
              f"{n * (n - 1)} ordered pairs, {test_name} ({how}): "
              f"{int(rej.sum())} rejections of H0 uncorrected (as in the paper), {int(rej_holm.sum())} after "
              "Holm's correction over the whole family.", ""]
    faster = sorted(((int(rej[:, j].sum()), names[j]) for j in range(n)), reverse=True)[:5]
    if faster and faster[0][0] > 0:
        lines += ["Configurations significantly faster than the most others (uncorrected): "
                  + ", ".join(f"{nm} ({k})" for k, nm in faster if k > 0) + ".", ""]
    lines += ["## Goodness of fit (`ks.csv`)", "",
              "Kolmogorov-Smirnov distance between the empirical distribution (below max time) and an exponential "
              "/ geometric model fitted to the same data by censoring-aware maximum likelihood; because the "
              f"parameters are fitted, p-values come from a parametric bootstrap ({bootstrap} replicates). The "
              "geometric model counts camera looks until acquisition.", "",
              "| config | exp rate (1/s) | D | p | geom p/look | D | p |", "|---|---:|---:|---:|---:|---:|---:|"]
    for r in ks:
        lines.append(f"| {r['config']} | {_fmt(r['exp_rate_per_s'], 4)} | {_fmt(r['exp_D'], 3)} | "
                     f"{_fmt(r['exp_p'], 3)} | {_fmt(r['geom_p_per_look'], 5)} | {_fmt(r['geom_D'], 3)} | "
                     f"{_fmt(r['geom_p'], 3)} |")
    rej_e = sum(1 for r in ks if r["exp_reject"] == 1)
    rej_g = sum(1 for r in ks if r["geom_reject"] == 1)
    lines += ["", f"Rejected at 5 %: exponential {rej_e} of {n}, geometric {rej_g} of {n} "
                  "(the paper rejected both models for its data).", ""]
    write_text(out / "report.md", "\n".join(lines))
    return {"names": names, "p": p, "p_holm": p_holm, "reject": rej, "reject_holm": rej_holm, "summary": summ,
            "paired": paired, "p_ranksum": p_ranksum,
            "ks": ks, "figures": figs}
