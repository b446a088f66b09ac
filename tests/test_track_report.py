"""The report of track-mode sweeps (issue 35 item 5, issue 36 item 1): the custody table and its figures, the
calibration table and ``cosim report --compare A B --metric custody|lost_time|error``, on a real sweep
(sweeps/track_smoke.toml: 2 configurations x 3 short track-mode trials on grid6, and a configuration of search
trials beside them), checked against the summaries the store keeps. One sweep and one report serve every test of
the module."""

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
    assert cli_main(["report", str(track_db), "--out", str(out)]) == 0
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
    """Both track configurations acquired the car in some trials and one did not in one (the report's exclusion is
    exercised), and some trial lost the car: else the tests below would check little."""
    assert set(summaries) == {"none", "hellinger"}
    acq = {c: _acquired(t) for c, t in summaries.items()}
    assert all(len(a) >= 2 for a in acq.values())
    assert sum(len(a) for a in acq.values()) < 6
    assert any(t["losses"] for a in acq.values() for t in a.values())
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
                "error_median_m": np.median([t["error_m"]["best"]["median"] for t in acq]),
                "error_p95_m": np.median([t["error_m"]["best"]["p95"] for t in acq]),
                "mass_near_mean": np.mean([t["mass_near"]["best"] for t in acq])}
        for k, v in want.items():
            assert float(r[k]) == pytest.approx(v, rel=1e-12), (cfg, k)
        assert (f"| {cfg} | {len(trials)} | {len(acq)} | {want['custody_median']:.3f} | "
                f"{want['detected_median']:.3f} | {want['lost_s_median']:.1f} | {want['losses_per_trial']:.2f} |") in md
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
    ax = loss_lengths_figure(losses, 10.0).axes[0]
    dots = [ln for ln in ax.lines if ln.get_marker() == "o"]
    for name, x, _ in losses:
        want = sorted(v for t in _acquired(summaries[name]).values() for v in t["loss_lengths_s"])
        assert sorted(x.tolist()) == pytest.approx(want)
        assert all(v > 10.0 for v in want)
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


@pytest.mark.parametrize("metric,key", [("custody", ("custody",)), ("lost_time", ("lost_s",)),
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
    nd, u = (3, "") if metric == "custody" else (2, " s" if metric == "lost_time" else " m")
    assert f"median none {np.median(xa):.{nd}f}{u}, hellinger {np.median(xb):.{nd}f}{u}" in out
    assert f"shift none - hellinger: {hodges_lehmann(xa - xb):+.{nd}f}{u}" in out
    assert f"(H1: none {'higher' if metric == 'custody' else 'lower'})" in out


def test_metric_errors_exit_2_with_one_line_naming_the_key(track_db, tmp_path, capsys):
    cases = [(["--compare", "none", "hellinger", "--metric", "speed"], "--metric: unknown metric 'speed'"),
             (["--metric", "custody", "--out", str(tmp_path / "r")], "--metric: compares two configurations")]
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
