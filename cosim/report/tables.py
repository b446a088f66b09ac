"""Tables: markdown and plain-text tables, the report's CSV files, and the cells the study tables share.

Every table that ``cosim report`` writes and that the study tools in ``tools/`` print is formatted here,
so a column looks the same wherever it appears: :func:`markdown` (a markdown table), :class:`TextTable`
(fixed-width columns, printed row by row), :func:`write_csv` (atomically), and the cells
:func:`fmt`, :func:`interval` and :func:`quartile_range`.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from cosim.common.atomic import write_text


def fmt(v: Any, nd: int = 1) -> str:
    """``v`` with ``nd`` decimals; empty for None and non-finite floats."""
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.{nd}f}"
    return str(v)


def interval(v: float, lo: float, hi: float, nd: int = 1, *, unit: str = "") -> str:
    """An estimate with its interval, signed: ``+1.2 [-0.4, +2.9]`` (``+1.2 s [-0.4, +2.9]`` with ``unit="s"``)."""
    return f"{v:+.{nd}f}{' ' + unit if unit else ''} [{lo:+.{nd}f}, {hi:+.{nd}f}]"


def quartile_range(times: np.ndarray, nd: int = 1) -> tuple[str, str]:
    """``(median, "q25–q75")`` of a sample, as cells."""
    q = np.quantile(times, [0.25, 0.5, 0.75])
    return f"{q[1]:.{nd}f}", f"{q[0]:.{nd}f}–{q[2]:.{nd}f}"


def markdown(header: Sequence[str], rows: Iterable[Sequence[Any]], *, right: Iterable[int] = ()) -> str:
    """A markdown table: ``header``, then ``rows`` (cells converted with ``str``); the columns whose
    indices are in ``right`` are right-aligned."""
    right = set(right)
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---:" if i in right else "---" for i in range(len(header))) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


@dataclass(frozen=True)
class TextTable:
    """Fixed-width plain-text columns, for tables printed a row at a time while a long study runs.

    ``columns``: ``(title, width, format spec)``; the first column is left-aligned, the others right.
    """

    columns: tuple[tuple[str, int, str], ...]

    def header(self) -> str:
        """The titles, aligned as the rows are."""
        return " ".join(f"{t:{'<' if i == 0 else '>'}{w}}" for i, (t, w, _) in enumerate(self.columns))

    def row(self, *values: Any) -> str:
        """One row: each value formatted with its column's spec and width."""
        return " ".join(f"{v:{'<' if i == 0 else '>'}{w}{spec}}"
                        for i, (v, (_, w, spec)) in enumerate(zip(values, self.columns)))


def write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    """Write a CSV file atomically."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    write_text(path, buf.getvalue())


# ---------------------------------------------------------------------- the report's and the CLI's tables
def summary_table(summary: list[dict[str, Any]]) -> str:
    """report.md's per-configuration table (the rows of :func:`cosim.report.estimators.summary_rows`); a
    quantile that lies on censored trials is marked ``>=``."""

    def q(v: float, T: float) -> str:
        if not math.isfinite(v):
            return ""
        return (">= " if math.isfinite(T) and v >= T - 1e-9 else "") + f"{v:.1f}"

    header = ["config", "n", "capture rate", "mean (captured)", "q25", "median", "q75", "KM median", "failed",
              "timeout"]
    return markdown(header, ([r["config"], r["n"], f"{fmt(100 * r['capture_rate'], 0)} %", fmt(r["mean_captured_s"]),
                              q(r["q25_s"], r["max_time_s"]), q(r["median_s"], r["max_time_s"]),
                              q(r["q75_s"], r["max_time_s"]), fmt(r["km_median_s"]), r["failed"], r["timeout"]]
                             for r in summary), right=range(1, len(header)))


def ks_table(ks: list[dict[str, Any]]) -> str:
    """report.md's goodness-of-fit table (the rows of ``ks.csv``)."""
    header = ["config", "exp rate (1/s)", "D", "p", "geom p/look", "D", "p"]
    return markdown(header, ([r["config"], fmt(r["exp_rate_per_s"], 4), fmt(r["exp_D"], 3), fmt(r["exp_p"], 3),
                              fmt(r["geom_p_per_look"], 5), fmt(r["geom_D"], 3), fmt(r["geom_p"], 3)] for r in ks),
                    right=range(1, len(header)))


def format_compare(r: dict[str, Any]) -> str:
    """The paired comparison of :func:`cosim.report.estimators.compare` as a few lines of text."""
    pct = 100 * r["shift_of_b_median"]
    faster = "faster" if r["hl_shift_s"] < 0 else "slower"
    return "\n".join([
        f"{r['a']} vs {r['b']}: {r['n']} paired trials ({r['dropped']} dropped: failed or timed out in one of them)",
        f"  median {r['a']} {r['median_a_s']:.2f} s, {r['b']} {r['median_b_s']:.2f} s",
        f"  Hodges-Lehmann shift {r['a']} - {r['b']}: {r['hl_shift_s']:+.2f} s, 95 % bootstrap interval "
        f"[{r['hl_lo_s']:+.2f}, {r['hl_hi_s']:+.2f}] s ({pct:+.0f} % of {r['b']}'s median: {r['a']} {faster})",
        f"  Wilcoxon signed-rank: p = {r['p_a_faster']:.3g} (H1: {r['a']} faster), p = {r['p_two_sided']:.3g} "
        "(two-sided)",
    ])


# ---------------------------------------------------------------------- track measures
def custody_table(rows: list[dict[str, Any]]) -> str:
    """report.md's custody table (the rows of :func:`cosim.report.custody.custody_rows`)."""
    header = ["config", "trials", "acquired", "custody (median)", "detected", "lost s (median)", "losses / trial",
              "reacquire s (median)", "error m (median)", "error p95 m", "mass near (mean)"]
    return markdown(header, ([r["config"], r["trials"], r["acquired"], fmt(r["custody_median"], 3),
                              fmt(r["detected_median"], 3), fmt(r["lost_s_median"]), fmt(r["losses_per_trial"], 2),
                              fmt(r["reacquire_s_median"]), fmt(r["error_median_m"]), fmt(r["error_p95_m"]),
                              fmt(r["mass_near_mean"], 3)]
                             for r in rows), right=range(1, len(header)))


def custody_baseline_table(rows: list[dict[str, Any]]) -> str:
    """report.md's table of the track measures against the baseline (the rows of
    :func:`cosim.report.custody.baseline_rows`): per configuration, each measure's Hodges-Lehmann shift with its
    95 % interval and the pairs it rests on, ``**`` where Holm's p < 0.05, ``*`` where only the uncorrected is."""
    metrics = list(dict.fromkeys(r["metric"] for r in rows))
    configs = list(dict.fromkeys((r["config"], r["baseline"]) for r in rows))
    by = {(r["config"], r["baseline"], r["metric"]): r for r in rows}

    def cell(r):
        if r["n"] == 0:
            return "— (n 0)"
        nd = 3 if r["metric"] == "custody" else 1
        mark = "**" if r["p_holm"] < 0.05 else ("*" if r["p_two_sided"] < 0.05 else "")
        return f"{interval(r['hl_shift'], r['hl_lo'], r['hl_hi'], nd)}{mark} (n {r['n']})"

    units = {r["metric"]: r["unit"] for r in rows}
    header = ["config", "baseline"] + [m + (f" ({units[m]})" if units[m] else "") for m in metrics]
    return markdown(header, ([c, b] + [cell(by[c, b, m]) for m in metrics] for c, b in configs),
                    right=range(2, len(header)))


def calibration_table(rows: list[dict[str, Any]]) -> str:
    """report.md's calibration table (the rows of :func:`cosim.report.custody.calibration_rows`)."""
    def ratio(r):
        if r["ratio"] is None:
            return "— (nothing seen)"
        hi = "∞" if r["ratio_hi"] is None or not math.isfinite(r["ratio_hi"]) else f"{r['ratio_hi']:.2f}"
        return f"{r['ratio']:.2f} [{r['ratio_lo']:.2f}, {hi}]"

    header = ["config", "trials", "frames", "predicted", "seen", "ratio P/S [95 %]", "z", "calibrated", "stopping"]
    return markdown(header, ([r["config"], r["trials"], r["frames"], fmt(r["predicted"]), r["seen"], ratio(r),
                              fmt(r["z_score"], 2), "yes" if r["calibrated"] else "no", r["stopping"]]
                             for r in rows), right=range(1, 7))


def format_compare_metric(r: dict[str, Any]) -> str:
    """The paired comparison of :func:`cosim.report.custody.compare_metric` as a few lines of text."""
    u = f" {r['unit']}" if r["unit"] else ""
    nd = 3 if not r["unit"] else 2
    pct = 100 * r["shift_of_b_median"]
    side = ("higher" if r["hl_shift"] > 0 else "lower") if r["hl_shift"] != 0 else "level"
    return "\n".join([
        f"{r['a']} vs {r['b']} on {r['metric']} ({r['key']}): {r['n']} paired trials ({r['dropped']} dropped: failed "
        f"or timed out in one of them; {r['missing']} without the measure in one of them: not acquired"
        + (", or no filter" if r["metric"] == "error" else "") + ")",
        f"  median {r['a']} {r['median_a']:.{nd}f}{u}, {r['b']} {r['median_b']:.{nd}f}{u}",
        f"  Hodges-Lehmann shift {r['a']} - {r['b']}: {r['hl_shift']:+.{nd}f}{u}, 95 % bootstrap interval "
        f"[{r['hl_lo']:+.{nd}f}, {r['hl_hi']:+.{nd}f}]{u} ({pct:+.0f} % of {r['b']}'s median: {r['a']} {side})",
        f"  Wilcoxon signed-rank: p = {r['p_a_better']:.3g} (H1: {r['a']} {r['better']}), p = {r['p_two_sided']:.3g} "
        "(two-sided)",
    ])
