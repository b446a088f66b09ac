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

import numpy as np

from cosim.common.atomic import prepare_parent, write_text
from cosim.common.errors import UserError
from cosim.report import custody as cu
from cosim.report.estimators import BOOTSTRAP, RankTests, ks_rows, rank_tests, summary_rows
from cosim.report import baseline as bl
from cosim.report.figures import (baseline_heatmap_figure, best_figure, custody_time_figure, loss_lengths_figure,
                                  plot_boxes, plot_km, plot_matrix, save_figure)
from cosim.report.loading import ConfigData, TrackData, is_paired, load, load_track
from cosim.report.tables import (calibration_table, custody_baseline_table, custody_table, fmt, interval, ks_table,
                                 markdown, summary_table, write_csv)
from cosim.study.store import ResultsStore

TESTS = ("auto", "signed-rank", "rank-sum")


def report(db: str | os.PathLike, out: str | os.PathLike, *, bootstrap: int = BOOTSTRAP,
           test: str = "auto", baseline: str | None = None, across: str | None = None,
           best_by: list[str] | None = None, exclude: list[str] = (), reference: list[str] = (),
           interval_bootstrap: int = 2000, metric: str = "time") -> dict[str, Any]:
    """Write every table and figure of the report into ``out``; returns what was computed.

    ``test``: ``"auto"`` (the signed-rank test on the paired trials when the store's trials pair up,
    :func:`cosim.report.loading.is_paired`; the rank-sum test otherwise), ``"signed-rank"`` or ``"rank-sum"``.
    ``baseline`` (``"KEY=VALUE"``): every configuration against its group's configuration with that value
    (:mod:`cosim.report.baseline`), the heat map's columns the values of ``across``; ``best_by`` (keys): per
    context the best configuration with another value against the best with it, candidates matching an
    ``exclude`` pair left out, and both against the configuration matching every ``reference`` pair; their HL
    shifts' 95 % intervals from ``interval_bootstrap`` paired resamples (``bootstrap`` is the KS tests').

    Track-mode trials add the custody section (:mod:`cosim.report.custody`): the custody table, its figures, every
    track measure against the baseline (each group's with ``baseline``, else the first track configuration) and,
    with ``baseline``, the heat map of the measure ``metric`` names (``custody`` when it is ``time``).
    """
    if test not in TESTS:
        raise UserError(f"unknown test {test!r}; expected auto, signed-rank or rank-sum", key="--test")
    out = Path(out)
    data = load(db)
    if not data or all(c.times.size == 0 for c in data):
        raise UserError("no finished trials (captured or censored) in this store", file=str(db))
    if best_by and not baseline:
        raise UserError("needs --baseline KEY=VALUE (the side the best is compared with)", key="--best-by")
    base = (_baseline_parts(db, data, baseline, across, best_by, exclude, reference, interval_bootstrap)
            if baseline else None)
    track = load_track(db)
    cust = cu.custody_rows(track)
    cal = cu.calibration_rows(track)
    m = cu.metric(metric) if metric != "time" else None
    if m is not None and not cust:
        raise UserError("no track-mode trial in this store (sim.mission = \"track\")", file=str(db), key=m.key)
    cbase = _custody_baseline(db, data, track, baseline, across, interval_bootstrap, m) if cust else None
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
    if base is not None:
        figs += _write_baseline(out, base)
    if cust:
        figs += _write_custody(out, track, cust, cbase)
    if cal:
        _write_rows(out / "calibration.csv", cal)
    with ResultsStore(db, create=False) as st:
        meta = st.meta()
    text = _markdown(db, meta, data, summ, rt, ks, bootstrap)
    if cust:
        text += _custody_markdown(track, cust, cbase)
    if cal:
        text += _calibration_markdown(cal)
    if base is not None:
        text += _baseline_markdown(base)
    write_text(out / "report.md", text)
    return {"names": names, "p": rt.p, "p_holm": rt.p_holm, "reject": rt.reject, "reject_holm": rt.reject_holm,
            "custody": cust, "custody_baseline": None if cbase is None else cbase["rows"], "calibration": cal,
            "summary": summ, "paired": rt.paired, "p_ranksum": rt.p_ranksum, "ks": ks, "figures": figs,
            "baseline": None if base is None else base["rows"], "best": None if base is None else base["best"]}


def _baseline_parts(db, data, baseline, across, best_by, exclude, reference, B: int = 2000) -> dict[str, Any]:
    """The --baseline / --best-by tables (computed before anything is written: a bad key leaves no folder)."""
    with ResultsStore(db, create=False) as st:
        scenarios = {c["name"]: c.get("scenario_json") for c in st.configs()}
    described, varying = bl.describe(data, scenarios)
    key, value = bl.parse_pair(baseline, "--baseline")
    if across:
        bl.check_key(across, described, "--across")
    unmatched: list[str] = []
    rows = bl.baseline_rows(described, varying, key, value, unmatched=unmatched, B=B)
    groups = bl.group_keys(described, varying, key)
    if not rows:
        raise UserError(f"no configuration has a group mate with {key} = {value!r} (groups: configurations equal "
                        f"in {', '.join(groups) or 'nothing'})", key="--baseline")
    best = None
    if best_by:
        best = bl.best_rows(described, key, value, list(best_by),
                            exclude=[bl.parse_pair(x, "--exclude") for x in exclude],
                            reference=[bl.parse_pair(x, "--reference") for x in reference], B=B)
    return {"key": key, "value": value, "across": across, "rows": rows, "best": best, "by": list(best_by or ()),
            "exclude": list(exclude), "reference": list(reference), "varying": varying, "groups": groups,
            "unmatched": unmatched}


def _write_baseline(out: Path, base: dict[str, Any]) -> list[Path]:
    rows = base["rows"]
    cols = list(dict.fromkeys(k for r in rows for k in r))
    write_csv(out / "baseline.csv", cols, [[r.get(c) for c in cols] for r in rows])
    name = f"{base['key']}={base['value']}"
    figs = save_figure(baseline_heatmap_figure(rows, base["key"], base["across"], name), out, "baseline_heatmap")
    if base["best"]:
        cols = list(dict.fromkeys(k for r in base["best"] for k in r))
        write_csv(out / "best.csv", cols, [[r.get(c) for c in cols] for r in base["best"]])
        figs += save_figure(best_figure(base["best"], name), out, "best_vs_best")
    return figs


def _baseline_markdown(base: dict[str, Any]) -> str:
    key, value = base["key"], base["value"]
    lines = ["", f"## Against the baseline {key} = {value} (`baseline.csv`, `baseline_heatmap.png`)", "",
             f"Groups: configurations equal in {', '.join(base['groups']) or 'nothing'} (the keys that vary, "
             f"but {key} and the keys that follow from another). Each configuration against its "
             "group's baseline on the paired trials: the Hodges-Lehmann shift (negative: faster) with its bootstrap "
             "95 % interval, as % of the baseline's median; two-sided signed-rank p, and Holm's correction over "
             f"the {len(base['rows'])} comparisons."
             + (f" Without a baseline in their group (not compared): {', '.join(base['unmatched'])}."
                if base["unmatched"] else ""), ""]
    lines.append(markdown(["configuration", "baseline", "n", "median", "baseline median", "HL shift [95 %]",
                           "% of baseline", "p", "p (Holm)"],
                          [[r["config"], r["baseline"], r["n"], fmt(r["median_a_s"]), fmt(r["median_b_s"]),
                            interval(r["hl_shift_s"], r["hl_lo_s"], r["hl_hi_s"], unit="s"),
                            fmt(100 * r["shift_of_b_median"], 0), f"{r['p_two_sided']:.3g}", f"{r['p_holm']:.3g}"]
                           for r in base["rows"]], right=range(2, 9)))
    lines += ["", "![against the baseline](baseline_heatmap.png)", ""]
    if base["best"]:
        lines += [f"## The best with {key} != {value} against the best with {key} = {value} (`best.csv`, `best_vs_best.png`)", "",
                  f"Per context ({', '.join(base['by'])}): the configuration with {key} = {value} of lowest median, "
                  "and against it every other candidate"
                  + (f" (left out: {', '.join(base['exclude'])})" if base["exclude"] else "")
                  + ": one-sided signed-rank test that the candidate is faster, Holm over the candidates; the "
                  "row shows the candidate with the largest shift. (Choosing the best baseline-side configuration "
                  "on the same trials favours that side.)"
                  + (f" Reference: {', '.join(base['reference'])}." if base["reference"] else ""), ""]
        hdr = ["context", "best without", "best with", "HL shift [95 %]", "% of without", "p (Holm)"]
        if base["reference"]:
            hdr += ["with vs reference", "without vs reference"]
        body = []
        for r in base["best"]:
            row = [r["context"], r["best_without"], r["best_with"],
                   interval(r["with_vs_without_hl_shift_s"], r["with_vs_without_hl_lo_s"],
                            r["with_vs_without_hl_hi_s"], unit="s"),
                   fmt(100 * r["with_vs_without_shift_of_b_median"], 0), f"{r['with_vs_without_p_holm']:.3g}"]
            if base["reference"]:
                row += [f"{100 * r[f'{s}_vs_reference_shift_of_b_median']:+.0f} % (p {r[f'{s}_vs_reference_p_two_sided']:.2g})"
                        if f"{s}_vs_reference_shift_of_b_median" in r else "—" for s in ("with", "without")]
            body.append(row)
        lines += [markdown(hdr, body, right=range(3, len(hdr))), "", "![best against best](best_vs_best.png)", ""]
    return "\n".join(lines)


def _custody_baseline(db, data, track, baseline, across, B, m) -> dict[str, Any] | None:
    """The track measures against the baseline (before anything is written): None without a pair to compare."""
    scenarios = None
    if baseline:
        with ResultsStore(db, create=False) as st:
            scenarios = {c["name"]: c.get("scenario_json") for c in st.configs()}
    try:
        pairs, what = cu.baseline_pairs(track, data, scenarios, baseline, across)
    except UserError as exc:  # (the search configurations may have the baseline; a note says why there is none)
        return {"rows": [], "what": "", "note": str(exc), "metric": m, "key": None, "across": across}
    if not pairs:
        return None
    key = bl.parse_pair(baseline, "--baseline")[0] if baseline else None
    return {"rows": cu.baseline_rows(track, pairs, B=B), "what": what, "note": "", "key": key, "across": across,
            "metric": m or cu.METRICS["custody"]}


def _write_custody(out: Path, track: list[TrackData], rows: list[dict[str, Any]],
                   cbase: dict[str, Any] | None) -> list[Path]:
    """custody.csv, custody_baseline.csv and the figures of the track measures."""
    _write_rows(out / "custody.csv", rows)
    figs = []
    if cbase is not None and cbase["rows"]:
        _write_rows(out / "custody_baseline.csv", cbase["rows"])
        if cbase["key"]:  # (the heat map's rows are the baseline key's values)
            m = cbase["metric"]
            sel = [r for r in cbase["rows"] if r["metric"] == m.name and r["n"] > 0]
            if sel:
                figs += save_figure(baseline_heatmap_figure(sel, cbase["key"], cbase["across"], "baseline",
                                                            blue=f"lower {m.name}", what=m.name),
                                    out, "custody_baseline_heatmap")
    tracked = [td for td in track if td.has_track.any()]
    curves = [(td.name, *cu.custody_curve(td)) for td in tracked]
    figs += save_figure(custody_time_figure(curves), out, "custody_time")
    loss_s = [float(np.nanmax(td.values["loss_s"])) for td in tracked if np.isfinite(td.values["loss_s"]).any()]
    losses = [(td.name, np.concatenate([x for x in td.loss_lengths_s] or [np.zeros(0)]), int(td.acquired.sum()))
              for td in tracked]
    figs += save_figure(loss_lengths_figure(losses, min(loss_s) if len(set(loss_s)) == 1 else None), out,
                        "loss_lengths")
    return figs


def _custody_markdown(track: list[TrackData], rows: list[dict[str, Any]], cbase: dict[str, Any] | None) -> str:
    loss_s = sorted({float(x) for td in track for x in td.values["loss_s"][np.isfinite(td.values["loss_s"])]})
    near = sorted({float(x) for td in track for x in td.values["near_m"][np.isfinite(td.values["near_m"])]})
    lines = ["", "## Custody after the acquisition (`custody.csv`, `custody_time.png`, `loss_lengths.png`)", "",
             "Track-mode trials (`sim.mission = \"track\"`): from the camera frame after the acquisition to the end "
             "of the trial. `custody`: the share of frames with the car inside at least one footprint (and seen); "
             "`detected`: with a true detection; `lost s`: the total length of the gaps longer than `track.loss_s` "
             f"({', '.join(f'{x:g}' for x in loss_s) or '—'} s), `losses / trial` their mean count, `reacquire s` "
             "each trial's mean time to reacquire (the length of a loss that ended with the car back in custody; "
             "the median over the trials with one); `error m`: the "
             "distance of the team's best belief estimate to the car, each trial's median, and `error p95 m` each "
             "trial's 95th percentile, as medians over the trials; `mass near`: the best UAV's belief mass within "
             f"`track.near_m` ({', '.join(f'{x:g}' for x in near) or '—'} m) of the car, mean over frames and trials "
             "(docs/method.md, \"Search and track\"). Medians and means are over the trials that acquired the car (column "
             "`acquired` of `trials`); a trial without an acquisition has no custody measures and is left out "
             "(`cosim report --compare A B --metric custody|lost_time|losses|reacquire|error` pairs the trials both "
             "acquired in).",
             "", custody_table(rows), "",
             "![custody against time since acquisition](custody_time.png)", "",
             "![loss lengths](loss_lengths.png)", ""]
    if cbase is not None:
        lines += _custody_baseline_markdown(cbase)
    return "\n".join(lines)


def _custody_baseline_markdown(cbase: dict[str, Any]) -> list[str]:
    head = ["### Against the baseline (`custody_baseline.csv`"
            + (", `custody_baseline_heatmap.png`)" if cbase["key"] and cbase["rows"] else ")"), ""]
    if not cbase["rows"]:
        return head + [f"No track configuration to compare: {cbase['note']}", ""]
    m = cbase["metric"]
    lines = head + [
        f"Each track configuration against {cbase['what']}, on the trials both acquired the car in (paired by "
        "trial index): the Hodges-Lehmann shift config − baseline with its 95 % bootstrap interval and the pairs "
        "(n), `**` where the two-sided signed-rank p < 0.05 after Holm's correction over the table's comparisons "
        "of that measure, `*` uncorrected only. Higher custody is better; less lost time, fewer losses, a "
        "shorter time to reacquire and a smaller error are. `reacquire` pairs only the trials with a loss that "
        "ended in both.", "", custody_baseline_table(cbase["rows"]), ""]
    if cbase["key"] and any(r["metric"] == m.name and r["n"] > 0 for r in cbase["rows"]):
        lines += [f"The heat map shows {m.name} (`--metric` chooses it): {m.what}, its shift as % of the "
                  "baseline's median.", "", "![track measure against the baseline](custody_baseline_heatmap.png)",
                  ""]
    return lines


def _calibration_markdown(rows: list[dict[str, Any]]) -> str:
    rule = {"first positive": "up to and including each UAV's first positive reading (search trials)",
            "end": "to the fixed end of the trial (track trials)"}
    found = {s for r in rows for s in r["stopping"].split("+") if s}
    stops = [s for s in rule if s in found] + sorted(found - set(rule))
    lines = ["", "## Calibration of the beliefs (`calibration.csv`)", "",
             "Per configuration, summed over its trials and UAVs: `predicted`, each filter's mass inside its own "
             "footprint before each frame's update (C(S) of eq. 34), against `seen`, the frames with the car inside "
             "(and seen). A calibrated filter has E[seen] = E[predicted]; the ratio P/S > 1 is over-confidence. The "
             "interval is P / (S ± 1.96 √V), V the summed C(1 − C); `calibrated`: it contains 1 "
             "(`cosim.belief.calibration.interval`). The sums run "
             + "; ".join(rule.get(s, s) for s in stops)
             + ": a stopping time of each filter's own data, where the identity is exact; the acquisition is not one "
             "when a false positive does not end the trial (docs/method.md, \"Calibration\").", "",
             calibration_table(rows), ""]
    return "\n".join(lines)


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
    lines += ["## Per configuration (`summary.csv`)", "", summary_table(summ), "",
              "Two medians, two estimators: `median` is the sample median, censored trials counted at "
              "`max_time_s` (for an even n the mean of the two middle times); `KM median` is the time at which "
              "the Kaplan-Meier estimate first has half the trials acquired: always an observed acquisition time "
              "(for an even n the earlier of the two middle ones), with censored and timed-out trials leaving the "
              "risk set at the time they ended instead of counting as `max_time_s`, and empty when fewer than half "
              "were acquired. They are equal when more than half were acquired, n is odd and no trial timed out."]
    lines += ["", "## Figures", "",
              "* `fig7_boxes.png` / `.svg` — Fig. 7 style: a panel per team size, x = planning horizon "
              "(R = random search), colour = communication distance; boxes at the 0.25/0.5/0.75 quantiles, "
              "whiskers at the range.",
              "* `km.png` / `.svg` — Kaplan-Meier curves of the time to acquisition (censoring handled properly).",
              f"* `fig8_wilcoxon.png` — Fig. 8 style: at (row i, column j) an open circle when the {rt.name} "
              "accepts H<sub>1</sub>: t<sub>i</sub> > t<sub>j</sub> at 5 % (column j is significantly faster), "
              "a dot otherwise. `fig8_wilcoxon_holm.png` is the same with Holm's correction (both one size).", "",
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
