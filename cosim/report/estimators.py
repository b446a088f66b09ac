"""The paper's §5.2 estimators and tests on the samples of :mod:`cosim.report.loading`.

Tests. For every ordered pair (row i, column j) the one-tailed Wilcoxon rank-sum (Mann-Whitney U)
test of H1: t_i > t_j at 5 % (the paper's Fig. 8), or on paired trials the signed-rank test; Holm's
correction over a family of p-values. KS goodness of fit against exponential and geometric models per
configuration, with parameters fitted (censoring-aware MLE) from the same data, so p-values come from a
parametric bootstrap (Lilliefors' idea) rather than the KS table. Paired shifts: the Hodges-Lehmann
estimate with a percentile-bootstrap interval. Kaplan-Meier curves use the censoring properly.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from cosim.report.loading import ConfigData, pair_up

ALPHA = 0.05
BOOTSTRAP = 199  # parametric bootstrap replicates for the KS p-values (p resolution 1/200)
_MAX_GEOM_STEPS = 20000  # the geometric model's time unit is coarsened so max_time / unit stays below this


# ---------------------------------------------------------------------- small estimators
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


class RankSample:
    """A sample prepared for many rank-sum tests: sorted values and tie counts."""

    def __init__(self, x: np.ndarray) -> None:
        self.x = np.sort(np.asarray(x, dtype=float))
        self.u, self.c = np.unique(self.x, return_counts=True)
        self.tie = float(np.sum(self.c.astype(float) ** 3 - self.c))


def mwu_greater(a: RankSample, b: RankSample) -> float:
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
    prepared = [RankSample(s) for s in samples]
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



# ---------------------------------------------------------------------- paired comparisons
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


def bootstrap_interval(d: np.ndarray, statistic: Callable[[np.ndarray], float], *, level: float = 0.95,
                       B: int = 2000, seed: int = 0,
                       batch: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over the paired differences ``d`` (resampled with
    replacement, ``B`` times, from a generator seeded with ``seed``); NaNs for an empty ``d``. ``batch``, the
    same statistic of each row of a (B, n) array at once, gives the same interval faster (the same draws)."""
    d = np.asarray(d, dtype=float)
    n = d.size
    if n == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    if batch is not None:  # (one draw of n per resample, as below: the same stream)
        est = batch(d[np.stack([rng.integers(0, n, n) for _ in range(B)])])
    else:
        est = np.empty(B)
        for b in range(B):
            est[b] = statistic(d[rng.integers(0, n, n)])
    lo, hi = np.quantile(est, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def hl_interval(d: np.ndarray, *, level: float = 0.95, B: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of :func:`hodges_lehmann` (pairs resampled with replacement)."""
    i, j = np.triu_indices(np.asarray(d).size)
    # few pairs: the resamples' medians at once (faster up to ~1 000 Walsh averages, ~45 pairs; slower beyond)
    batch = (lambda x: np.median((x[:, i] + x[:, j]) / 2.0, axis=1)) if i.size <= 1024 else None
    return bootstrap_interval(d, lambda x: np.median((x[i] + x[j]) / 2.0), level=level, B=B, seed=seed,
                              batch=batch)


def mean_difference(a: ConfigData, b: ConfigData, *, B: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """The mean paired difference of the times a − b (censored trials at the limit) and its percentile
    bootstrap 95 % interval: ``(mean, lo, hi)``, NaNs when no trial pairs up."""
    pr = pair_up(a, b)
    d = pr.a - pr.b
    if d.size == 0:
        return math.nan, math.nan, math.nan
    lo, hi = bootstrap_interval(d, np.mean, B=B, seed=seed)
    return float(d.mean()), lo, hi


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
    """One row per configuration: counts, capture rate, mean over captured trials, quartiles (censored
    trials at ``max_time_s``) and the Kaplan-Meier median."""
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


# ---------------------------------------------------------------------- the report's families
@dataclass
class RankTests:
    """The rank tests of every ordered pair (row i, column j), H1: t_i > t_j (Fig. 8)."""

    paired: bool  # the signed-rank test on paired trials (else the rank-sum test)
    p: np.ndarray  # the test's p-values, NaN on the diagonal
    p_holm: np.ndarray  # Holm-adjusted over the n(n-1) ordered pairs
    reject: np.ndarray  # p < ALPHA (uncorrected, as in the paper)
    reject_holm: np.ndarray
    p_ranksum: np.ndarray  # the rank-sum p-values (the same as ``p`` when unpaired)

    @property
    def name(self) -> str:
        """What the test is, in words."""
        return ("one-tailed Wilcoxon signed-rank test on the paired trials" if self.paired
                else "one-tailed Wilcoxon rank-sum test")


def rank_tests(data: list[ConfigData], paired: bool) -> RankTests:
    """Every ordered pair's one-tailed test: signed-rank on the paired trials when ``paired``, rank-sum
    otherwise (the rank-sum matrix is computed in both cases), with Holm's correction over the family."""
    n = len(data)
    p_ranksum = wilcoxon_matrix([c.times for c in data])
    p = signed_rank_matrix(data) if paired else p_ranksum
    off = ~np.eye(n, dtype=bool)
    p_holm = np.full_like(p, np.nan)
    p_holm[off] = holm(p[off])
    rej = np.nan_to_num(p, nan=1.0) < ALPHA
    rej_holm = np.nan_to_num(p_holm, nan=1.0) < ALPHA
    rej[~off] = rej_holm[~off] = False
    return RankTests(paired, p, p_holm, rej, rej_holm, p_ranksum)


def ks_rows(data: list[ConfigData], bootstrap: int = BOOTSTRAP) -> list[dict[str, Any]]:
    """KS goodness of fit of the exponential and geometric models per configuration (the rows of ``ks.csv``);
    each configuration's bootstrap has its own generator, seeded from its name."""
    rows = []
    for c in data:
        seed = int.from_bytes(hashlib.sha256(c.name.encode()).digest()[:8], "little")
        rng = np.random.default_rng(np.random.SeedSequence([2017, seed]))
        e = ks_exponential(c.times, c.captured, c.max_time_s, rng=rng, B=bootstrap)
        g = ks_geometric(c.times, c.captured, c.max_time_s, c.unit_s, rng=rng, B=bootstrap)
        rows.append({"config": c.name, "n": int(c.times.size), "captured": int(c.captured.sum()),
                     "exp_rate_per_s": e["rate"], "exp_D": e["D"], "exp_p": e["p"],
                     "exp_reject": int(e["p"] < ALPHA) if math.isfinite(e["p"]) else "",
                     "geom_unit_s": g["unit_s"], "geom_p_per_look": g["p_look"], "geom_D": g["D"], "geom_p": g["p"],
                     "geom_reject": int(g["p"] < ALPHA) if math.isfinite(g["p"]) else ""})
    return rows
