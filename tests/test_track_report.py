"""The report of track-mode sweeps (issue 35 item 5, issue 36 item 1): the custody table and its figures, the track
measures against the baseline, the calibration table and ``cosim report --compare A B --metric ...``, on a real
sweep (sweeps/track_smoke.toml: 2 configurations x 3 short track-mode trials on grid6, and a configuration of
search trials beside them), checked against the summaries the store keeps. One sweep and one report (with
``--baseline comms.fusion=none --metric lost_time``) serve every test of the module."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cosim.cli.main import main as cli_main
from cosim.study.store import ResultsStore

ROOT = Path(__file__).resolve().parents[1]
TRACK = ROOT / "sweeps" / "track_smoke.toml"


@pytest.fixture(scope="module")
def track_db(tmp_path_factory):
    db = tmp_path_factory.mktemp("track") / "track.db"
    assert cli_main(["sweep", str(TRACK), "--db", str(db), "--workers", "1", "--quiet"]) == 0
    return db


@pytest.fixture(scope="module")
def report_dir(track_db):
    out = track_db.parent / "report"
    assert cli_main(["report", str(track_db), "--out", str(out), "--baseline", "comms.fusion=none",
                     "--metric", "lost_time"]) == 0
    return out


@pytest.fixture(scope="module")
def summaries(track_db) -> dict[str, dict[int, dict]]:
    """config -> trial -> the stored summary, of the track-mode configurations."""
    out: dict[str, dict[int, dict]] = {}
    with ResultsStore(track_db, create=False) as st:
        for cfg, trial, text in st.select(["config", "trial", "summary_json"]):
            if cfg != "search":
                out.setdefault(cfg, {})[trial] = json.loads(text)
    return out


def _acquired(trials: dict[int, dict]) -> dict[int, dict]:
    return {k: s["track"] for k, s in trials.items() if s["track"]["acquired_s"] is not None}


def test_the_sweep_holds_what_the_tests_need(summaries):
    """Both track configurations acquired the car in two common trials and one did not in one (the report's
    exclusion is exercised), some trial lost the car and some loss ended (a time to reacquire), both in a common
    trial: else the tests below would check little."""
    assert set(summaries) == {"none", "hellinger"}
    acq = {c: _acquired(t) for c, t in summaries.items()}
    assert all(len(a) >= 2 for a in acq.values()) and len(set(acq["none"]) & set(acq["hellinger"])) >= 2
    assert sum(len(a) for a in acq.values()) < 6
    assert any(t["losses"] for a in acq.values() for t in a.values())
    assert any(acq["none"][k]["reacquire_s"] and acq["hellinger"][k]["reacquire_s"]
               for k in set(acq["none"]) & set(acq["hellinger"]))
    for t in (t for a in acq.values() for t in a.values()):  # a loss that ended is a loss; the last may be open
        assert t["reacquire_s"] == t["loss_lengths_s"][:len(t["reacquire_s"])]
        assert len(t["loss_lengths_s"]) - len(t["reacquire_s"]) == (1 if t["custody_1hz"].endswith("0") and
                                                                    t["losses"] > len(t["reacquire_s"]) else 0)
    assert len({len(t["custody_1hz"]) for a in acq.values() for t in a.values()}) > 1  # acquired at different times


def test_custody_table_agrees_with_the_stored_summaries(report_dir, summaries):
    import csv

    rows = {r["config"]: r for r in csv.DictReader((report_dir / "custody.csv").open())}
    assert set(rows) == {"none", "hellinger"}  # the search trials have no custody
    md = (report_dir / "report.md").read_text()
    for cfg, trials in summaries.items():
        acq = list(_acquired(trials).values())
        r = rows[cfg]
        assert int(r["trials"]) == len(trials) and int(r["acquired"]) == len(acq)
        want = {"custody_median": np.median([t["custody"] for t in acq]),
                "detected_median": np.median([t["detected_share"] for t in acq]),
                "lost_s_median": np.median([t["lost_s"] for t in acq]),
                "losses_per_trial": np.mean([t["losses"] for t in acq]),
                "reacquire_s_median": np.median([np.mean(t["reacquire_s"]) for t in acq if t["reacquire_s"]]),
                "error_median_m": np.median([t["error_m"]["best"]["median"] for t in acq]),
                "error_p95_m": np.median([t["error_m"]["best"]["p95"] for t in acq]),
                "mass_near_mean": np.mean([t["mass_near"]["best"] for t in acq])}
        for k, v in want.items():
            assert float(r[k]) == pytest.approx(v, rel=1e-12), (cfg, k)
        assert (f"| {cfg} | {len(trials)} | {len(acq)} | {want['custody_median']:.3f} | "
                f"{want['detected_median']:.3f} | {want['lost_s_median']:.1f} | {want['losses_per_trial']:.2f} | "
                f"{want['reacquire_s_median']:.1f} |") in md
    assert "![custody against time since acquisition](custody_time.png)" in md


def test_custody_figure_is_drawn_from_the_trials_custody_strings(report_dir, summaries, track_db):
    """custody_time.png exists, and the figure's lines are the share of trials in custody at each second since the
    acquisition over the trials still running, recomputed here from the stored custody_1hz strings."""
    from cosim.report.custody import custody_curve
    from cosim.report.figures import custody_time_figure
    from cosim.report.loading import load_track

    for ext in ("png", "svg"):
        assert (report_dir / f"custody_time.{ext}").stat().st_size > 5000
        assert (report_dir / f"loss_lengths.{ext}").stat().st_size > 5000
    tracks = [td for td in load_track(track_db) if td.name != "search"]
    curves = [(td.name, *custody_curve(td)) for td in tracks]
    top, bottom = custody_time_figure(curves).axes
    for (name, tau, share, running), line, count in zip(curves, top.lines, bottom.lines):
        strings = [t["custody_1hz"] for t in _acquired(summaries[name]).values()]
        n = max(len(s) for s in strings)
        want_running = [sum(len(s) > k for s in strings) for k in range(n)]
        want_share = [sum(s[k] == "1" for s in strings if len(s) > k) / want_running[k] for k in range(n)]
        assert running.tolist() == want_running and running[0] == len(strings)
        np.testing.assert_allclose(share, want_share, rtol=1e-12)
        np.testing.assert_allclose(line.get_ydata(), want_share, rtol=1e-12)
        np.testing.assert_array_equal(count.get_ydata(), want_running)
        assert line.get_label().startswith(name)


def test_loss_lengths_figure_pools_every_loss(track_db, summaries):
    from cosim.report.figures import loss_lengths_figure
    from cosim.report.loading import load_track

    tracks = [td for td in load_track(track_db) if td.name != "search"]
    losses = [(td.name, np.concatenate(td.loss_lengths_s), int(td.acquired.sum())) for td in tracks]
    ax = loss_lengths_figure(losses, 3.0).axes[0]
    dots = [ln for ln in ax.lines if ln.get_marker() == "o"]
    for name, x, _ in losses:
        want = sorted(v for t in _acquired(summaries[name]).values() for v in t["loss_lengths_s"])
        assert sorted(x.tolist()) == pytest.approx(want)
        assert all(v > 3.0 for v in want)
    assert sorted(v for d in dots for v in d.get_xdata()) == pytest.approx(sorted(v for _, x, _ in losses for v in x))


def test_calibration_table_sums_the_trials_and_gives_the_interval(report_dir, summaries):
    import csv

    from cosim.belief.calibration import interval

    rows = {r["config"]: r for r in csv.DictReader((report_dir / "calibration.csv").open())}
    md = (report_dir / "report.md").read_text()
    for cfg, trials in summaries.items():
        cal = [s["belief"]["calibration"] for s in trials.values()]
        P, S, V = (sum(c[k] for c in cal) for k in ("predicted", "seen", "variance"))
        iv = interval(P, S, V)
        r = rows[cfg]
        assert float(r["predicted"]) == pytest.approx(P, rel=1e-12) and int(r["seen"]) == S
        assert float(r["ratio_lo"]) == pytest.approx(iv["ratio_lo"]) and float(r["ratio_hi"]) == pytest.approx(iv["ratio_hi"])
        assert r["stopping"] == "end" and r["calibrated"] == str(iv["calibrated"]) and int(r["trials"]) == 3
        assert (f"| {cfg} | 3 | {sum(c['frames'] for c in cal)} | {P:.1f} | {S} | {iv['ratio']:.2f} "
                f"[{iv['ratio_lo']:.2f}, {iv['ratio_hi']:.2f}] | {iv['z_score']:.2f} | "
                f"{'yes' if iv['calibrated'] else 'no'} | end |") in md
    assert rows["search"]["stopping"] == "first positive"  # each UAV's sum stops at its first positive
    assert ("The sums run up to and including each UAV's first positive reading (search trials); to the fixed end "
            "of the trial (track trials)") in md


@pytest.mark.parametrize("metric,key", [("custody", ("custody",)), ("lost_time", ("lost_s",)), ("losses", ("losses",)),
                                        ("error", ("error_m", "best", "median"))])
def test_compare_on_a_track_measure_pairs_the_trials_both_acquired_in(track_db, summaries, capsys, metric, key):
    from cosim.report.estimators import hodges_lehmann

    def value(t):
        for k in key:
            t = t[k]
        return t

    a, b = _acquired(summaries["none"]), _acquired(summaries["hellinger"])
    both = sorted(set(a) & set(b))
    xa, xb = np.array([value(a[k]) for k in both]), np.array([value(b[k]) for k in both])
    assert cli_main(["report", str(track_db), "--compare", "none", "hellinger", "--metric", metric]) == 0
    out = capsys.readouterr().out
    assert f"none vs hellinger on {metric}" in out
    assert f"{len(both)} paired trials (0 dropped" in out and f"{3 - len(both)} without the measure" in out
    nd, u = {"custody": (3, ""), "losses": (3, ""), "lost_time": (2, " s"), "error": (2, " m")}[metric]
    assert f"median none {np.median(xa):.{nd}f}{u}, hellinger {np.median(xb):.{nd}f}{u}" in out
    assert f"shift none - hellinger: {hodges_lehmann(xa - xb):+.{nd}f}{u}" in out
    assert f"(H1: none {'higher' if metric == 'custody' else 'lower'})" in out


def test_metric_errors_exit_2_with_one_line_naming_the_key(track_db, tmp_path, capsys):
    cases = [(["--compare", "none", "hellinger", "--metric", "speed"], "--metric: unknown metric 'speed'"),
             (["--metric", "speed", "--out", str(tmp_path / "r")], "--metric: unknown metric 'speed'")]
    for args, msg in cases:
        assert cli_main(["report", str(track_db), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and msg in err, err
    assert not (tmp_path / "r").exists()


def test_compare_with_search_trials_on_a_track_measure_is_exit_2_naming_the_key(track_db, capsys):
    assert cli_main(["report", str(track_db), "--compare", "hellinger", "search", "--metric", "custody"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "track.custody" in err and "'search' has no track block" in err, err
    assert cli_main(["report", str(track_db), "--compare", "hellinger", "search"]) == 0  # the acquisition time
    assert "hellinger vs search: 3 paired trials" in capsys.readouterr().out


def _value(t: dict, metric: str):
    """A trial's value of a --metric measure, from its stored track block (None: it has none)."""
    if metric == "reacquire":
        return float(np.mean(t["reacquire_s"])) if t["reacquire_s"] else None
    if metric == "error":
        return t["error_m"]["best"]["median"]
    return t[{"custody": "custody", "lost_time": "lost_s", "losses": "losses"}[metric]]


def test_track_measures_against_the_baseline_are_paired_shifts_with_intervals(report_dir, summaries):
    """custody_baseline.csv: hellinger against its group's none (--baseline comms.fusion=none) on every track
    measure, the HL shift of the trials both acquired in (and, for reacquire, both had a loss that ended) with its
    interval around it; report.md's table shows it, and the heat map is of --metric's measure (lost_time)."""
    import csv

    from cosim.report.estimators import hodges_lehmann

    rows = {r["metric"]: r for r in csv.DictReader((report_dir / "custody_baseline.csv").open())}
    assert set(rows) == {"custody", "lost_time", "losses", "reacquire", "error"}
    a, b = _acquired(summaries["hellinger"]), _acquired(summaries["none"])
    md = (report_dir / "report.md").read_text()
    cells = []
    for metric, r in rows.items():
        assert (r["config"], r["baseline"], r["group"]) == ("hellinger", "none", "all")
        both = [k for k in sorted(set(a) & set(b)) if _value(a[k], metric) is not None and _value(b[k], metric) is not None]
        d = np.array([_value(a[k], metric) - _value(b[k], metric) for k in both], dtype=float)
        assert int(r["n"]) == len(both) > 0, metric
        assert float(r["hl_shift"]) == pytest.approx(hodges_lehmann(d), abs=1e-12)
        assert float(r["hl_lo"]) <= float(r["hl_shift"]) <= float(r["hl_hi"])
        assert int(r["missing"]) == 3 - len(both) and int(r["dropped"]) == 0
        nd = 3 if metric == "custody" else 1
        cells.append(f"{float(r['hl_shift']):+.{nd}f} [{float(r['hl_lo']):+.{nd}f}, {float(r['hl_hi']):+.{nd}f}]")
    assert all(c in md for c in cells)
    assert "against each group's configuration with `comms.fusion = none`" in md
    assert "The heat map shows lost_time (`--metric` chooses it)" in md
    assert (report_dir / "custody_baseline_heatmap.png").stat().st_size > 5000
    assert (report_dir / "baseline.csv").exists()  # the acquisition time against the same baseline, as before


def test_without_baseline_the_track_configurations_are_compared_with_the_first(track_db):
    from cosim.report.custody import baseline_pairs
    from cosim.report.loading import load_track

    pairs, what = baseline_pairs(load_track(track_db))
    assert pairs == [{"config": "hellinger", "baseline": "none", "group": "all"}]  # (the search has no track block)
    assert "first track configuration, `none`" in what


def test_a_track_metric_on_a_store_without_track_trials_is_exit_2_naming_the_key(tmp_path, capsys):
    db = tmp_path / "search.db"
    with ResultsStore(db) as st:
        st.put_configs([{"name": n, "position": i, "max_time_s": 60.0, "camera_rate_hz": 4.0}
                        for i, n in enumerate(("a", "b"))])
        st.put_many([{"config": n, "trial": k, "status": "captured", "captured": 1, "acquisition_time_s": 10.0 + k,
                      "max_time_s": 60.0, "sim_time_s": 10.0 + k} for n in ("a", "b") for k in range(3)])
        st.set_meta({"sweep_name": "search only", "master_seed": 1})
    out = tmp_path / "r"
    assert cli_main(["report", str(db), "--out", str(out), "--metric", "reacquire"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "track.reacquire_s" in err and "no track-mode trial" in err, err
    assert not out.exists()  # (checked before anything is written)
