"""cosim.report: estimators against hand calculations and scipy, and the report on synthetic stores."""

from __future__ import annotations

import csv
import math

import matplotlib.colors
import numpy as np
import pytest
from scipy.stats import mannwhitneyu

import cosim
from cosim import report
from cosim.report.figures import team_panels
from cosim.cli.main import main as cli_main
from cosim.study.store import ResultsStore

PNG = b"\x89PNG\r\n\x1a\n"


def make_store(path, samples: dict[str, np.ndarray], *, max_time_s=900.0, params=None, failed=None):
    """A results store with one row per sample value (>= max_time_s means censored)."""
    params = params or {}
    with ResultsStore(path) as st:
        st.put_configs([dict({"name": n, "position": i, "max_time_s": max_time_s, "camera_rate_hz": 4.0},
                             **params.get(n, {})) for i, n in enumerate(samples)])
        rows = []
        for n, xs in samples.items():
            for k, x in enumerate(np.asarray(xs, float)):
                cap = x < max_time_s
                rows.append({"config": n, "trial": k, "status": "captured" if cap else "censored",
                             "captured": int(cap), "acquisition_time_s": float(x) if cap else None,
                             "max_time_s": max_time_s, "sim_time_s": float(min(x, max_time_s))})
            for k in range(failed.get(n, 0) if failed else 0):
                rows.append({"config": n, "trial": 10_000 + k, "status": "failed", "error": "boom"})
        st.put_many(rows)
        st.set_meta({"sweep_name": "synthetic", "master_seed": 1})
    return path


# ---------------------------------------------------------------------- estimators
def test_kaplan_meier_by_hand():
    # times 1, 2+, 3, 3, 5+ (+ = censored): S(1) = 4/5, S(3) = 4/5 * (1 - 2/3) = 4/15
    t, s = report.kaplan_meier([1, 2, 3, 3, 5], [True, False, True, True, False])
    assert t.tolist() == [0, 1, 3]
    assert np.allclose(s, [1, 0.8, 0.8 / 3])
    assert report.km_quantile(t, s, 0.5) == 3
    # no censoring: KM is one minus the empirical CDF
    x = np.array([4.0, 1.0, 2.0, 2.0])
    t, s = report.kaplan_meier(x, np.ones(4, bool))
    assert np.allclose(s, [1, 0.75, 0.25, 0.0])
    t, s = report.kaplan_meier([7.0, 8.0], [False, False])  # nothing observed
    assert s.tolist() == [1.0] and math.isnan(report.km_quantile(t, s))


def test_holm_by_hand():
    adj = report.holm(np.array([0.01, 0.04, 0.03, 0.005]))
    assert np.allclose(adj, [0.03, 0.06, 0.06, 0.02])
    assert np.allclose(report.holm(np.array([0.5, np.nan])), [1.0, 1.0])


@pytest.mark.parametrize("n1,n2", [(3, 5), (9, 12), (40, 40), (120, 300)])
def test_rank_sum_matches_scipy(n1, n2):
    rng = np.random.default_rng(n1 * 1000 + n2)
    a = np.round(rng.exponential(10, n1))  # rounded: ties
    b = np.round(rng.exponential(13, n2))
    a[:1] = b[:2] = 900.0  # censored ties
    for x, y in ((a, b), (b, a)):
        want = mannwhitneyu(x, y, alternative="greater").pvalue
        got = report.mwu_greater(report.RankSample(x), report.RankSample(y))
        assert got == pytest.approx(want, rel=1e-9, abs=1e-15)


def test_ks_bootstrap_is_calibrated_and_rejects_another_model():
    """Fitted-parameter KS: under the model, p is ~uniform (about 5 % below 0.05); far from it, p is small."""
    T = 900.0
    low_e = low_g = 0
    rates = []
    for s in range(40):
        x = np.random.default_rng(s).exponential(120.0, 200)
        cap = x < T
        e = report.ks_exponential(np.minimum(x, T), cap, T, rng=np.random.default_rng(100 + s), B=99)
        g = report.ks_geometric(np.minimum(x, T), cap, T, 0.25, rng=np.random.default_rng(200 + s), B=99)
        rates.append(e["rate"])
        low_e += e["p"] < 0.05
        low_g += g["p"] < 0.05
    assert np.mean(rates) == pytest.approx(1 / 120, rel=0.05)
    assert low_e <= 7 and low_g <= 7  # 5 % of 40 is 2; binomial tail well below 7
    # a narrow uniform is far from any exponential / geometric
    u = np.random.default_rng(9).uniform(100, 120, 200)
    assert report.ks_exponential(u, np.ones(200, bool), T, rng=np.random.default_rng(3))["p"] < 0.05
    assert report.ks_geometric(u, np.ones(200, bool), T, 0.25, rng=np.random.default_rng(4))["p"] < 0.05


# ---------------------------------------------------------------------- report
def test_report_marks_exactly_the_faster_pairs(tmp_path):
    rng = np.random.default_rng(11)
    slow = rng.exponential(300.0, 60)
    slow[:5] = 900.0  # some censored
    fast = rng.exponential(30.0, 60)
    db = make_store(tmp_path / "s.db", {"Fast": fast, "SlowA": slow, "SlowB": slow.copy()}, failed={"SlowB": 2})
    out = tmp_path / "rep"
    assert cli_main(["report", str(db), "--out", str(out)]) == 0
    res = report.report(db, out)
    names = res["names"]
    assert names == ["Fast", "SlowA", "SlowB"]
    expected = {("SlowA", "Fast"), ("SlowB", "Fast")}
    got = {(names[i], names[j]) for i, j in zip(*np.nonzero(res["reject"]))}
    got_holm = {(names[i], names[j]) for i, j in zip(*np.nonzero(res["reject_holm"]))}
    assert got == expected and got_holm == expected
    for stem in ("fig7_boxes", "fig8_wilcoxon", "fig8_wilcoxon_holm", "km"):
        png = (out / f"{stem}.png").read_bytes()
        assert png.startswith(PNG) and len(png) > 2000
        assert (out / f"{stem}.svg").stat().st_size > 1000
    with open(out / "wilcoxon_matrix.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["row \\ column", "Fast", "SlowA", "SlowB"]
    assert rows[2] == ["SlowA", "o", "", "."] and rows[3] == ["SlowB", "o", ".", ""]
    with open(out / "wilcoxon_pairs.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 6
    summ = {r["config"]: r for r in res["summary"]}
    assert summ["SlowB"]["failed"] == 2 and summ["SlowB"]["n"] == 60
    assert summ["SlowA"]["capture_rate"] == pytest.approx((slow < 900).mean())
    assert summ["SlowA"]["mean_captured_s"] == pytest.approx(slow[slow < 900].mean())
    assert summ["Fast"]["median_s"] == pytest.approx(np.median(fast))
    md = (out / "report.md").read_text()
    assert "censored" in md and "fig8_wilcoxon.png" in md and "| SlowB |" in md
    assert (out / "ks.csv").exists() and (out / "summary.csv").exists()
    # the two medians are told apart, and H1 is written with subscripts (in markdown, t_i would turn italic)
    assert "Two medians, two estimators" in md and "`KM median` is the time at which the Kaplan-Meier" in md
    assert "t<sub>i</sub> > t<sub>j</sub>" in md and "t_i" not in md
    # Fig. 8's two versions have one size, whatever their test's name, and their labels use mathtext subscripts
    sizes = {stem: (out / f"{stem}.png").read_bytes()[16:24] for stem in ("fig8_wilcoxon", "fig8_wilcoxon_holm")}
    assert len(set(sizes.values())) == 1, sizes
    from cosim.report.figures import matrix_figure

    fig = matrix_figure(names, res["reject"], "a test")
    assert "$t_i > t_j$" in fig.axes[0].get_ylabel() and "_" not in fig.axes[0].get_ylabel().replace("$t_i > t_j$", "").replace("$H_1$", "")


def test_report_fig7_layout_and_censored_quantiles(tmp_path):
    """Paper-style names and parameters: grouped by team size, 'R' for random, '>=' for censored quantiles."""
    rng = np.random.default_rng(3)
    samples, params = {}, {}
    for a in (2, 4):
        for d in (0.05, 1.0):
            for p in (1, 3):
                samples[f"A{a}D{round(100 * d)}P{p}"] = rng.exponential(400 / (a * p * (1 + d)), 30)
        samples[f"A{a}Rand"] = np.full(30, 120.0)  # all censored
    params = {n: report.config_from_name(n) for n in samples}
    params = {n: {"agents": v["agents"], "planner": v["planner"], "horizon_edges": v.get("horizon_edges"),
                  "comm_radius_frac": v.get("comm_radius_frac")} for n, v in params.items()}
    db = make_store(tmp_path / "p.db", samples, max_time_s=120.0, params=params)
    res = report.report(db, tmp_path / "rep")
    data = report.load(db)
    assert [g for g, _ in team_panels(data)] == ["2 agents", "4 agents"]
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| A2Rand | 30 | 0 % |" in md and ">= 120.0" in md
    i, j = res["names"].index("A2Rand"), res["names"].index("A4Rand")
    assert res["p"][i, j] == 1.0 and not res["reject"][i, j]  # all ties: no evidence
    assert (tmp_path / "rep" / "fig7_boxes.png").read_bytes().startswith(PNG)


def test_report_errors(tmp_path, capsys):
    assert cli_main(["report", str(tmp_path / "missing.db"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "junk.db").write_text("not sqlite at all, " * 100)
    assert cli_main(["report", str(tmp_path / "junk.db"), "--out", str(tmp_path / "o")]) == 2
    empty = make_store(tmp_path / "e.db", {})
    assert cli_main(["report", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "no finished trials" in capsys.readouterr().err


def test_report_on_a_large_store_holds_every_row(tmp_path):
    """The paper's 30 configurations with 1 000 trials each (30 000 rows): the report reads them all, and each
    configuration's count and median are the samples' (docs/sweeps.md has its time on 100 000 rows, measured:
    no timed assertion here)."""
    rng = np.random.default_rng(0)
    names = [f"A{a}D{d}P{p}" for a in (2, 4, 6) for d in (5, 20, 100) for p in (1, 3, 5)] + \
            ["A2Rand", "A4Rand", "A6Rand"]
    per = 1000
    samples = {n: np.round(rng.exponential(50 + 10 * i, per), 2) for i, n in enumerate(names)}
    params = {n: report.config_from_name(n) for n in names}
    db = make_store(tmp_path / "big.db", samples, params=params)
    with ResultsStore(db, create=False) as st:
        assert st.count() == per * len(names)
    res = report.report(db, tmp_path / "rep")
    summ = {r["config"]: r for r in res["summary"]}
    assert sorted(summ) == sorted(names)
    for n, xs in samples.items():
        assert summ[n]["n"] == per and summ[n]["median_s"] == pytest.approx(np.median(np.minimum(xs, 900.0)))


# ---------------------------------------------------------------------- paired statistics
def make_paired_store(path, samples: dict[str, np.ndarray], *, lost: dict[str, dict[int, str]] | None = None,
                      max_time_s=900.0, master_seed=7):
    """A sweep-like store: trial k of every configuration faces the same target (one master seed);
    ``lost[config][k]`` = "failed" or "timeout" replaces that trial's row."""
    lost = lost or {}
    with ResultsStore(path) as st:
        st.put_configs([{"name": n, "position": i, "max_time_s": max_time_s, "camera_rate_hz": 4.0}
                        for i, n in enumerate(samples)])
        rows = []
        for n, xs in samples.items():
            for k, x in enumerate(np.asarray(xs, float)):
                base = {"config": n, "trial": k, "master_seed": master_seed, "max_time_s": max_time_s}
                if k in lost.get(n, {}):
                    rows.append({**base, "status": lost[n][k], "sim_time_s": 10.0})
                    continue
                cap = x < max_time_s
                rows.append({**base, "status": "captured" if cap else "censored", "captured": int(cap),
                             "acquisition_time_s": float(x) if cap else None, "sim_time_s": float(min(x, max_time_s))})
        st.put_many(rows)
        st.set_meta({"sweep_name": "paired", "master_seed": master_seed})
    return path


def _paired_data(tmp_path):
    rng = np.random.default_rng(5)
    base = rng.exponential(120.0, 40) + 5.0
    fast = np.maximum(1.0, base * 0.7 + rng.normal(0, 5, 40))
    base[3] = fast[3] = 900.0  # both censored: a zero difference
    lost = {"A": {5: "failed"}, "B": {9: "timeout", 5: "failed"}}
    db = make_paired_store(tmp_path / "p.db", {"A": fast, "B": base, "C": base[::-1].copy()}, lost=lost)
    keep = np.array([k not in (5, 9) for k in range(40)])
    return db, fast[keep], base[keep]


def test_compare_matches_scipy_and_brute_force_on_fixed_data(tmp_path):
    from scipy.stats import wilcoxon

    db, a, b = _paired_data(tmp_path)
    data = {c.name: c for c in report.load(db)}
    assert report.is_paired(list(data.values()))
    r = report.compare(data["A"], data["B"], B=500)
    assert r["n"] == 38 and r["dropped"] == 2  # trial 5 failed in both, 9 timed out in B: two pairs dropped
    assert r["p_a_faster"] == pytest.approx(wilcoxon(b, a, alternative="greater").pvalue, rel=1e-12)
    assert r["p_two_sided"] == pytest.approx(wilcoxon(a, b).pvalue, rel=1e-12)
    d = a - b
    walsh = [(d[i] + d[j]) / 2 for i in range(d.size) for j in range(i, d.size)]
    assert r["hl_shift_s"] == pytest.approx(np.median(walsh), rel=1e-12)
    assert r["hl_lo_s"] < r["hl_shift_s"] < r["hl_hi_s"] < 0  # A is faster, the interval excludes 0
    assert r["median_a_s"] == pytest.approx(np.median(a)) and r["median_b_s"] == pytest.approx(np.median(b))
    # the paired test sees what the unpaired one needs more data for
    assert r["p_a_faster"] < mannwhitneyu(b, a, alternative="greater").pvalue


def test_report_uses_the_signed_rank_test_on_paired_stores_and_compare_prints(tmp_path, capsys):
    from scipy.stats import wilcoxon

    db, a, b = _paired_data(tmp_path)
    res = report.report(db, tmp_path / "rep", bootstrap=9)
    assert res["paired"]
    i, j = res["names"].index("B"), res["names"].index("A")
    assert res["p"][i, j] == pytest.approx(wilcoxon(b, a, alternative="greater").pvalue, rel=1e-12)
    assert (tmp_path / "rep" / "ranksum_pairs.csv").exists()
    assert "signed-rank" in (tmp_path / "rep" / "report.md").read_text()
    # the rank-sum test stays available, and is what the report gives unpaired stores
    np.testing.assert_allclose(res["p_ranksum"], report.wilcoxon_matrix([c.times for c in report.load(db)]))
    assert cli_main(["report", str(db), "--compare", "A", "B"]) == 0
    out = capsys.readouterr().out
    assert "38 paired trials (2 dropped" in out and "Hodges-Lehmann" in out and "signed-rank" in out
    assert cli_main(["report", str(db), "--compare", "A", "nope"]) == 2
    assert "nope" in capsys.readouterr().err
    assert cli_main(["report", str(db)]) == 2  # neither --out nor --compare


# ---------------------------------------------------------------------- the planner kind
def test_an_eig_configuration_is_a_planner_configuration_not_random_search(tmp_path):
    """Random search is planner kind random or random_goal; eig (and mi) plan on a belief. The Fig. 7 boxes
    put eig in a planner cluster of its own (labelled by kind and horizon, coloured by comm range), the
    random searchers in R (gold, khaki); the Kaplan-Meier curves draw only the random searchers dashed."""
    from cosim.report.figures import boxes_figure, km_figure

    rng = np.random.default_rng(2)
    samples = {n: rng.exponential(100.0, 12) for n in ("A4D100P3", "A4D100Eig", "A4Rand", "A4RandGoal")}
    common = {"agents": 4, "comm_radius_frac": 1.0}
    params = {"A4D100P3": {**common, "planner": "mi", "horizon_edges": 3},
              "A4D100Eig": {**common, "planner": "eig", "horizon_edges": 3},
              "A4Rand": {"agents": 4, "planner": "random"}, "A4RandGoal": {"agents": 4, "planner": "random_goal"}}
    data = report.load(make_store(tmp_path / "k.db", samples, params=params))
    assert {c.name: c.random for c in data} == {"A4D100P3": False, "A4D100Eig": False, "A4Rand": True,
                                                 "A4RandGoal": True}
    ax = boxes_figure(data).axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["3", "eig 3", "R"]
    colours = [tuple(np.round(p.get_facecolor()[:3], 3)) for p in ax.patches]  # the boxes, in drawing order
    gold, khaki = (tuple(np.round(matplotlib.colors.to_rgb(c), 3)) for c in ("gold", "khaki"))
    assert colours[0] == colours[1] not in (gold, khaki) and (colours[2], colours[3]) == (gold, khaki)
    dashed = {ln.get_label(): ln.get_linestyle() == "--" for ln in km_figure(data).axes[0].get_lines()}
    assert dashed == {"A4D100P3": False, "A4D100Eig": False, "A4Rand": True, "A4RandGoal": True}


# ---------------------------------------------------------------------- figure layout
def _layout_data(tmp_path, shape: str):
    """Stores shaped like the studies: ``paper`` (2 team sizes x 9 + random), ``canyon`` (9 configurations
    that differ in what the boxes' axes do not show), ``smoke`` (two configurations, all captured)."""
    rng = np.random.default_rng(4)
    if shape == "paper":
        names = [f"A{a}D{d}P{p}" for a in (2, 4) for d in (5, 20, 100) for p in (1, 3, 5)] + \
                [f"A{a}Rand" for a in (2, 4)]
        params = {n: report.config_from_name(n) for n in names}
    elif shape == "canyon":
        names = [f"{o}{r}{f}" for o in ("On", "Off") for r in ("Disk", "Obs") for f in ("Hel", "Meas")] + ["OnObsHelH25"]
        params = {n: {"agents": 4, "planner": "mi", "horizon_edges": 3, "comm_radius_m": 150.0} for n in names}
    else:
        names = ["A2P3", "A2Rand"]
        params = {"A2P3": {"agents": 2, "planner": "mi", "horizon_edges": 3, "comm_radius_frac": 1.0},
                  "A2Rand": {"agents": 2, "planner": "random"}}
    samples = {n: np.minimum(rng.exponential(200.0, 30), 900.0 if shape == "paper" else 899.0) for n in names}
    return report.load(make_store(tmp_path / f"{shape}.db", samples, params=params))


@pytest.mark.parametrize("shape", ["paper", "canyon", "smoke"])
def test_report_figures_fill_their_canvas_with_legible_text(tmp_path, shape, figure_layout):
    from cosim.report.figures import boxes_figure, km_figure, matrix_figure

    data = _layout_data(tmp_path, shape)
    names = [c.name for c in data]
    reject = report.wilcoxon_matrix([c.times for c in data]) < 0.05
    for fig in (boxes_figure(data), km_figure(data), matrix_figure(names, reject, "title")):
        assert figure_layout(fig) == [], fig.axes[0].get_title()


# ---------------------------------------------------------------------- --baseline and --best-by
def make_design_store(path, design: dict[str, tuple[list[str], np.ndarray]], max_time_s=900.0):
    """A paired store whose configurations carry their scenarios (``design[name] = (overrides, times)``)."""
    import json

    import cosim

    with ResultsStore(path) as st:
        st.put_configs([{"name": n, "position": i, "max_time_s": max_time_s, "camera_rate_hz": 4.0,
                         "scenario_json": json.dumps(cosim.load_scenario(None, ov).to_dict(), sort_keys=True)}
                        for i, (n, (ov, _)) in enumerate(design.items())])
        rows = []
        for n, (_, xs) in design.items():
            for k, x in enumerate(np.asarray(xs, float)):
                cap = x < max_time_s
                rows.append({"config": n, "trial": k, "master_seed": 3, "max_time_s": max_time_s,
                             "status": "captured" if cap else "censored", "captured": int(cap),
                             "acquisition_time_s": float(x) if cap else None, "sim_time_s": float(min(x, max_time_s))})
        st.put_many(rows)
        st.set_meta({"sweep_name": "design", "master_seed": 3})
    return path


def test_report_baseline_compares_each_configuration_with_its_group_and_the_best_with_the_best(tmp_path):
    """Two speeds x {mi, eig} x {none, hellinger, centralized}: at 0.2 m/s hellinger takes 0.7 of none's time
    under eig and the same under mi; at 4 m/s nothing changes. Each row's shift and its group's baseline come
    out so, the heat map and tables are written, and per speed the best sharing team (centralized left out)
    meets the best team without."""
    rng = np.random.default_rng(11)
    base = rng.exponential(100.0, 60) + 20.0
    jitter = lambda: rng.normal(0, 1.0, 60)  # noqa: E731
    design = {}
    for v in (0.2, 4.0):
        for pl in ("mi", "eig"):
            slow = base * (1.3 if pl == "mi" else 1.0)
            for fu, factor in (("none", 1.0), ("hellinger", 0.7 if (v == 0.2 and pl == "eig") else 1.0),
                               ("centralized", 0.5)):
                t = np.maximum(1.0, slow * factor + (jitter() if fu != "none" else 0.0))
                design[f"{pl}_{fu}_v{v:g}"] = ([f"target.max_speed_mps={v}", f"planner.kind={pl}",
                                                f"comms.fusion={fu}"], t)
    # a rule with settings of its own (measurements' frame_max_age_s...) is still in its planner's group
    design["eig_measurements_v4"] = (["target.max_speed_mps=4.0", "planner.kind=eig", "comms.fusion=measurements"],
                                     design["eig_none_v4"][1] + 1.0)
    db = make_design_store(tmp_path / "d.db", design)
    res = report.report(db, tmp_path / "rep", bootstrap=20, interval_bootstrap=200, baseline="comms.fusion=none",
                        across="target.max_speed_mps", best_by=["target.max_speed_mps"],
                        exclude=["comms.fusion=centralized"],
                        reference=["planner.kind=mi", "comms.fusion=hellinger"])
    rows = {r["config"]: r for r in res["baseline"]}
    assert len(rows) == 9 and rows["eig_hellinger_v0.2"]["baseline"] == "eig_none_v0.2"
    assert rows["eig_measurements_v4"]["baseline"] == "eig_none_v4" and rows["eig_measurements_v4"]["hl_shift_s"] == 1.0

    def hl(a: str, b: str) -> float:  # Hodges-Lehmann shift of a - b (median of the Walsh averages) / b's median
        d = design[a][1] - design[b][1]
        return float(np.median((d[:, None] + d[None, :])[np.triu_indices(len(d))] / 2.0) / np.median(design[b][1]))

    assert rows["eig_hellinger_v0.2"]["shift_of_b_median"] == pytest.approx(hl("eig_hellinger_v0.2", "eig_none_v0.2"))
    assert -0.4 < rows["eig_hellinger_v0.2"]["shift_of_b_median"] < -0.3
    assert rows["eig_hellinger_v0.2"]["p_holm"] < 1e-6
    assert abs(rows["mi_hellinger_v4"]["shift_of_b_median"]) < 0.03
    assert rows["mi_centralized_v4"]["shift_of_b_median"] == pytest.approx(hl("mi_centralized_v4", "mi_none_v4"))
    best = {r["target.max_speed_mps"]: r for r in res["best"]}
    assert best[0.2]["best_without"] == "eig_none_v0.2" and best[0.2]["best_with"] == "eig_hellinger_v0.2"
    assert best[0.2]["with_vs_without_shift_of_b_median"] == pytest.approx(hl("eig_hellinger_v0.2", "eig_none_v0.2"))
    assert best[0.2]["with_vs_without_p_holm"] < 1e-6 and best[4.0]["with_vs_without_p_holm"] > 0.05
    assert best[0.2]["reference"] == "mi_hellinger_v0.2"
    assert best[0.2]["without_vs_reference_shift_of_b_median"] == pytest.approx(hl("eig_none_v0.2", "mi_hellinger_v0.2"))
    out = tmp_path / "rep"
    for f in ("baseline.csv", "best.csv", "baseline_heatmap.png", "best_vs_best.png"):
        assert (out / f).read_bytes()[:8] == PNG if f.endswith(".png") else (out / f).stat().st_size > 0
    md = (out / "report.md").read_text()
    assert "## Against the baseline comms.fusion = none" in md and "eig_hellinger_v0.2" in md
    with pytest.raises(cosim.UserError, match="comms"):
        report.report(db, tmp_path / "bad", baseline="comms.fusion=nothing")
    with pytest.raises(cosim.UserError, match="comms"):
        report.report(db, tmp_path / "bad", baseline="comms.no_such_key=1")
    assert not (tmp_path / "bad").exists()
