"""``cosim report DB --out DIR``: the paper's §5.2 statistics and Fig. 7/8-style figures of a results store,
written into a folder (CSV tables, PNG/SVG figures and ``report.md``).

Censoring. A trial that does not acquire the target by ``sim.max_time_s`` is *censored*. In the
quantiles, box plots and rank tests it counts as a time of ``max_time_s`` (a tie at ">= max time",
which is what a rank test needs: censored trials are slower than every captured one and equal to each
other); the figures say so. The mean is over captured trials only, shown beside the capture rate.
Kaplan-Meier curves use the censoring properly. Trials that failed or hit the wall-clock
``--trial-timeout`` are left out of the samples (counted in the table); timed-out trials enter the
Kaplan-Meier curves as censored at the simulated time they reached.

Tests. For every ordered pair (row i, column j) the one-tailed Wilcoxon test of H1: t_i > t_j at 5 % (the
paper's Fig. 8): signed-rank on the paired trials when the store's trials pair up, rank-sum otherwise;
uncorrected as in the paper and with Holm's correction over the family of all n(n-1) ordered pairs. KS
goodness of fit against exponential and geometric models per configuration, with parameters fitted
(censoring-aware MLE) from the same data, so p-values come from a parametric bootstrap (Lilliefors' idea)
rather than the KS table.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from cosim.common.atomic import prepare_parent, write_text
from cosim.common.errors import UserError
from cosim.report.estimators import BOOTSTRAP, RankTests, ks_rows, rank_tests, summary_rows
from cosim.report.figures import plot_boxes, plot_km, plot_matrix
from cosim.report.loading import ConfigData, is_paired, load
from cosim.report.tables import ks_table, summary_table, write_csv
from cosim.study.store import ResultsStore

TESTS = ("auto", "signed-rank", "rank-sum")


def report(db: str | os.PathLike, out: str | os.PathLike, *, bootstrap: int = BOOTSTRAP,
           test: str = "auto") -> dict[str, Any]:
    """Write every table and figure of the report into ``out``; returns what was computed.

    ``test``: ``"auto"`` (the signed-rank test on the paired trials when the store's trials pair up,
    :func:`cosim.report.loading.is_paired`; the rank-sum test otherwise), ``"signed-rank"`` or ``"rank-sum"``.
    """
    if test not in TESTS:
        raise UserError(f"unknown test {test!r}; expected auto, signed-rank or rank-sum", key="--test")
    out = Path(out)
    data = load(db)
    if not data or all(c.times.size == 0 for c in data):
        raise UserError("no finished trials (captured or censored) in this store", file=str(db))
    prepare_parent(out / "report.md", key="--out")  # only now: a failed report leaves no empty folder
    names = [c.name for c in data]
    n = len(data)
    summ = summary_rows(data)
    _write_rows(out / "summary.csv", summ)
    rt = rank_tests(data, is_paired(data) if test == "auto" else test == "signed-rank")
    _write_rank_tests(out, names, rt)
    ks = ks_rows(data, bootstrap)
    _write_rows(out / "ks.csv", ks)
    figs = plot_boxes(data, out) + plot_km(data, out)
    test_name = "paired signed-rank test" if rt.paired else "one-tailed rank-sum test"
    figs += plot_matrix(names, rt.reject, out, "fig8_wilcoxon", f"{test_name} at 5 %, uncorrected")
    figs += plot_matrix(names, rt.reject_holm, out, "fig8_wilcoxon_holm",
                        f"{test_name} at 5 %, Holm's correction over {n * (n - 1)} ordered pairs")
    with ResultsStore(db, create=False) as st:
        meta = st.meta()
    write_text(out / "report.md", _markdown(db, meta, data, summ, rt, ks, bootstrap))
    return {"names": names, "p": rt.p, "p_holm": rt.p_holm, "reject": rt.reject, "reject_holm": rt.reject_holm,
            "summary": summ, "paired": rt.paired, "p_ranksum": rt.p_ranksum, "ks": ks, "figures": figs}


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    cols = list(rows[0])
    write_csv(path, cols, [[r[c] for c in cols] for r in rows])


def _write_rank_tests(out: Path, names: list[str], rt: RankTests) -> None:
    n = len(names)
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    if rt.paired:  # the rank-sum test stays available beside the paired one
        write_csv(out / "ranksum_pairs.csv", ["row", "column", "p"],
                  [[names[i], names[j], rt.p_ranksum[i, j]] for i, j in pairs])
    write_csv(out / "wilcoxon_pairs.csv", ["row", "column", "p", "reject", "p_holm", "reject_holm"],
              [[names[i], names[j], rt.p[i, j], int(rt.reject[i, j]), rt.p_holm[i, j], int(rt.reject_holm[i, j])]
               for i, j in pairs])
    for stem, r in (("wilcoxon_matrix", rt.reject), ("wilcoxon_matrix_holm", rt.reject_holm)):
        write_csv(out / f"{stem}.csv", ["row \\ column"] + names,
                  [[names[i]] + ["" if i == j else ("o" if r[i, j] else ".") for j in range(n)] for i in range(n)])


def _markdown(db: str | os.PathLike, meta: dict[str, str], data: list[ConfigData], summ: list[dict[str, Any]],
              rt: RankTests, ks: list[dict[str, Any]], bootstrap: int) -> str:
    """The text of report.md."""
    names = [c.name for c in data]
    n = len(data)
    T = max((c.max_time_s for c in data if math.isfinite(c.max_time_s)), default=math.nan)
    lines = [f"# Sweep report: {meta.get('sweep_name', Path(db).stem)}", ""]
    lines += [f"Store `{db}`: {sum(c.n_rows for c in data)} rows, {n} configurations"
              + (f", master seed {meta['master_seed']}" if "master_seed" in meta else "")
              + (f", sweep file `{meta['sweep_file']}`" if "sweep_file" in meta else "") + ".", ""]
    lines += ["Times are seconds of simulated time to acquisition. Censored trials (no acquisition by "
              f"`sim.max_time_s` = {T:g} s) count as `max_time_s` in the quantiles, box plots and rank tests "
              "(ties at >= max time); a quantile marked `>=` lies on censored trials. The mean is over "
              "captured trials only. Failed and wall-clock-timed-out trials are excluded from the samples.", ""]
    lines += ["## Per configuration (`summary.csv`)", "", summary_table(summ)]
    lines += ["", "## Figures", "",
              "* `fig7_boxes.png` / `.svg` — Fig. 7 style: a panel per team size, x = planning horizon "
              "(R = random search), colour = communication distance; boxes at the 0.25/0.5/0.75 quantiles, "
              "whiskers at the range.",
              "* `km.png` / `.svg` — Kaplan-Meier curves of the time to acquisition (censoring handled properly).",
              f"* `fig8_wilcoxon.png` — Fig. 8 style: at (row i, column j) an open circle when the {rt.name} "
              "accepts H1: t_i > t_j at 5 % (column j is significantly faster), "
              "a dot otherwise. `fig8_wilcoxon_holm.png` is the same with Holm's correction.", "",
              "![Fig. 7](fig7_boxes.png)", "", "![Kaplan-Meier](km.png)", "", "![Fig. 8](fig8_wilcoxon.png)", ""]
    how = ("`scipy.stats.wilcoxon(alternative=\"greater\")` on the trials both configurations finished, "
           "paired by trial index (common random numbers); zero differences dropped" if rt.paired else
           "`scipy.stats.mannwhitneyu(alternative=\"greater\")`")
    lines += ["## Rank tests (`wilcoxon_pairs.csv`, `wilcoxon_matrix*.csv`)", "",
              f"{n * (n - 1)} ordered pairs, {rt.name} ({how}): "
              f"{int(rt.reject.sum())} rejections of H0 uncorrected (as in the paper), {int(rt.reject_holm.sum())} "
              "after Holm's correction over the whole family.", ""]
    faster = sorted(((int(rt.reject[:, j].sum()), names[j]) for j in range(n)), reverse=True)[:5]
    if faster and faster[0][0] > 0:
        lines += ["Configurations significantly faster than the most others (uncorrected): "
                  + ", ".join(f"{nm} ({k})" for k, nm in faster if k > 0) + ".", ""]
    lines += ["## Goodness of fit (`ks.csv`)", "",
              "Kolmogorov-Smirnov distance between the empirical distribution (below max time) and an exponential "
              "/ geometric model fitted to the same data by censoring-aware maximum likelihood; because the "
              f"parameters are fitted, p-values come from a parametric bootstrap ({bootstrap} replicates). The "
              "geometric model counts camera looks until acquisition.", "", ks_table(ks)]
    rej_e = sum(1 for r in ks if r["exp_reject"] == 1)
    rej_g = sum(1 for r in ks if r["geom_reject"] == 1)
    lines += ["", f"Rejected at 5 %: exponential {rej_e} of {n}, geometric {rej_g} of {n} "
                  "(the paper rejected both models for its data).", ""]
    return "\n".join(lines)
