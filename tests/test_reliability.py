"""Reliability: interrupts, faults, bad inputs at run time, property tests, long runs."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.cli.main import main
from cosim.belief.particles import ParticleBank
from cosim.belief.fusion import fuse, g_cost
from cosim.config.scenario import load_scenario
from cosim.agents.camera import footprint_corners, footprint_half_sizes, in_footprint, likelihood_factors
from cosim import run_trial
from cosim.engine import TrialRunner
from cosim.world.traffic import TARGET_ID, Traffic

ROOT = Path(__file__).resolve().parents[1]


def _rerun():
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


# ------------------------------------------------------------------ interrupts and faults
def test_sigint_closes_sumo_and_leaves_valid_outputs(tmp_path):
    rrd = tmp_path / "run.rrd"
    summary = tmp_path / "run.json"
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "--set", "camera.enabled=false",
                             "--set", "sim.max_time_s=36000", "--rrd", str(rrd), "--summary", str(summary)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait until the loop runs (the progress line appears), then interrupt
    deadline = time.time() + 120
    line = ""
    while time.time() < deadline and "real time" not in line:
        line = proc.stderr.readline()
    assert "real time" in line, "no progress line"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    s = json.loads(summary.read_text())
    assert s["status"] == "interrupted" and not s["captured"]
    assert 0 < s["sim_time_s"] < 36000
    assert "interrupted" in out
    assert subprocess.run([_rerun(), "rrd", "verify", str(rrd)], capture_output=True, timeout=120).returncode == 0
    assert not list(tmp_path.glob(".*.part"))


def test_repeated_sigint_during_trials_never_crashes(tmp_path):
    """Ctrl-C lands anywhere in the loop, also inside a compiled kernel's argument handling; the loop
    takes it cooperatively (the process once died with SIGSEGV ~1 in 6 such interrupts)."""
    sc = load_scenario(None, ["sim.max_time_s=36000", "camera.enabled=false"])  # never captured
    statuses = []
    with TrialRunner() as runner:
        for k in range(12):
            timer = threading.Timer(0.3 + 0.037 * k, os.kill, (os.getpid(), signal.SIGINT))
            timer.start()
            try:
                # a Ctrl-C that did not land ends the trial as "timeout" after 60 s instead of running 10 simulated
                # hours (seen once, on a machine at half speed: the CI run hung for many minutes)
                s = run_trial(sc, 50 + k, rrd=str(tmp_path / f"r{k}.rrd"), runner=runner, trial_timeout_s=60.0)
            finally:
                timer.cancel()
            statuses.append(s["status"])
            if s["status"] == "interrupted":
                assert 0 < s["sim_time_s"] < 36000
    assert statuses == ["interrupted"] * 12
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored


def test_removed_target_is_reinserted_and_counted(lab_net):
    with Traffic(lab_net, 0.05) as tr:
        tr.start(seed=3, rng=np.random.default_rng(3), max_speed_mps=8.0)
        for _ in range(100):
            tr.step()
        before = tr.pose()
        tr._libsumo.vehicle.remove(TARGET_ID)  # as SUMO does after a collision or teleport
        pose = tr.step()
        assert tr.reinsertions == 1
        assert pose.edge == before.edge or pose.edge in lab_net.successors(before.edge)
        for _ in range(400):
            pose = tr.step()
        assert 0 <= pose.edge < lab_net.n_edges and tr.reinsertions == 1


def test_start_position_off_the_network_exits_2(capsys):
    code = main(["run", "--set", "agents.start=[[0.0, 0.0], [5000.0, 0.0]]", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "agents.start" in err and "off the network" in err


def test_start_positions_too_close_exit_2(capsys):
    code = main(["run", "--set", "agents.start=[[0.0, 0.0], [4.0, 0.0]]", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "agents.start" in err and "collision radius" in err


def test_listed_start_positions_are_used():
    sc = load_scenario(None, ["agents.start=[[10.0, 0.0], [120.0, 110.0]]", "sim.max_time_s=5",
                              "camera.enabled=false"])
    with TrialRunner() as r:
        s = r.run(sc, seed=1)
    assert s["status"] == "censored"
    assert all(a["distance_m"] > 0 for a in s["agents"])


def test_weight_collapse_in_a_trial_never_reaches_the_summary():
    """α = 0: a detection where a filter has no particle collapses it; the trial goes on, no NaN."""
    sc = load_scenario(None, ["camera.alpha=0.0", "camera.beta=0.0", "filter.particles=50",
                              "filter.refresh_prob=0.0", "sim.max_time_s=120"])
    with TrialRunner() as r:
        s = r.run(sc, seed=2)
    json.dumps(s, allow_nan=False)
    assert s["status"] in ("captured", "censored")
    assert sum(a["filter_collapses"] for a in s["agents"]) > 0  # the case this test is about did happen


# ------------------------------------------------------------------ property tests
pmfs = st.integers(min_value=2, max_value=40).flatmap(
    lambda n: st.tuples(*[st.lists(st.floats(0, 1, allow_nan=False), min_size=n, max_size=n)] * 2))


def _norm(v):
    v = np.asarray(v, dtype=float)
    return v / v.sum() if v.sum() > 0 else None


@given(pmfs)
@settings(max_examples=200, deadline=None)
def test_fusion_properties(pair):
    p, q = _norm(pair[0]), _norm(pair[1])
    if p is None or q is None:
        return
    r = fuse(p, q)
    assert np.all(np.isfinite(r)) and np.all(r >= 0)
    assert r.sum() == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(r, fuse(q, p), atol=1e-12)  # symmetric
    np.testing.assert_allclose(fuse(p, p), p, atol=1e-12)  # idempotent
    assert np.all(r[(p == 0) & (q == 0)] == 0)  # zero bins stay zero
    assert g_cost(p, q, r) <= 2 - math.sqrt(2) + 1e-9  # Prop. 2
    assert g_cost(p, q, r) <= g_cost(p, q, p) + 1e-12 and g_cost(p, q, r) <= g_cost(p, q, q) + 1e-12


@given(st.floats(-200, 200), st.floats(-200, 200), st.floats(-math.pi, math.pi), st.floats(5, 80),
       st.floats(-60, 60), st.floats(-60, 60))
@settings(max_examples=300, deadline=None)
def test_footprint_geometry(cx, cy, yaw, alt, px, py):
    fov = (64.0, 50.0)
    xy = np.array([[cx, cy]])
    along, across = footprint_half_sizes(alt, fov)
    # a point given in the footprint's own frame: inside iff within the half sizes
    c, s = math.cos(yaw), math.sin(yaw)
    wx = cx + px * c - py * s
    wy = cy + px * s + py * c
    inside = in_footprint(np.array([[wx, wy]]), xy, np.array([yaw]), np.array([alt]), fov)[0]
    margin = 1e-7 * (1 + abs(cx) + abs(cy))
    if abs(px) < along - margin and abs(py) < across - margin:
        assert inside
    if abs(px) > along + margin or abs(py) > across + margin:
        assert not inside
    corners = footprint_corners(xy, np.array([yaw]), np.array([alt]), fov)[0]
    sides = np.hypot(*np.diff(np.vstack([corners, corners[:1]]), axis=0).T)
    np.testing.assert_allclose(sorted(sides), sorted([2 * across, 2 * across, 2 * along, 2 * along]), rtol=1e-9)


@given(st.integers(0, 2**31 - 1), st.lists(st.tuples(st.floats(0.05, 3.0), st.integers(0, 1)), min_size=1,
                                           max_size=12))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_filter_invariants(lab_net, seed, frames):
    rng = np.random.default_rng(seed)
    bank = ParticleBank(lab_net, 2, 300, max_speed_mps=8.0, refresh_prob=0.01, rng=rng)
    for dt, z in frames:
        bank.predict(dt)
        xy = rng.random((2, 2)) * 120
        along, across = footprint_half_sizes(np.array([20.0, 30.0]), (64, 50))
        bank.observe(likelihood_factors(np.array([z, 1 - z]), 0.02, 0.1), xy, rng.random(2) * 6, along, across)
        bank.resample_if_needed()
        assert bank.edge.shape == (2, 300)
        assert bank.edge.min() >= 0 and bank.edge.max() < lab_net.n_edges
        assert np.all(bank.s >= 0) and np.all(bank.s <= lab_net.length[bank.edge] + 1e-9)
        assert np.all(np.isfinite(bank.w)) and np.all(bank.w >= 0)
        np.testing.assert_allclose(bank.w.sum(axis=1), 1.0, rtol=1e-9)
        np.testing.assert_allclose(bank.histogram().sum(axis=1), 1.0, rtol=1e-9)


# ------------------------------------------------------------------ long runs (CI_SLOW=1)
def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def test_hour_long_trial_keeps_memory_flat():
    """An hour of simulated time (72 000 ticks, 14 400 comms ticks of 2 UAVs fusing): memory stays within
    10 % of its level after the first fifth (two hours and then 4 UAVs until the suite needed the room)."""
    sc = load_scenario(None, ["camera.enabled=false", "sim.max_time_s=3600", "agents.count=2",
                              "comms.radius_frac=1.0"])
    samples = []
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            samples.append(_rss_mb())
            time.sleep(0.2)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    with TrialRunner() as r:
        s = r.run(sc, seed=1)
    stop.set()
    th.join()
    assert s["status"] == "censored" and s["sim_time_s"] == pytest.approx(3600)
    warm = samples[len(samples) // 5]
    assert max(samples[len(samples) // 5:]) < 1.10 * warm, (warm, max(samples))


def test_a_long_sweep_leaks_no_files_or_processes(tmp_path):
    """160 short trials on two workers: the sweep's open files stay flat from its first fifth to its end (a leak
    of one descriptor per trial would add about 60), and nothing it started outlives it."""
    sweep = tmp_path / "many.toml"
    sweep.write_text('name = "many"\ntrials = 80\nseed = 1\n[set]\n"sim.max_time_s" = 3.0\n'
                     '"filter.particles" = 200\n[configs.MI]\n"planner.kind" = "mi"\n'
                     '[configs.R]\n"planner.kind" = "random"\n')
    db = tmp_path / "many.db"
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "sweep", str(sweep), "--db", str(db), "--quiet",
                             "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    import sqlite3

    fds: list[tuple[int, int]] = []  # (trials stored, the sweep's and its workers' open descriptors)
    try:
        while proc.poll() is None:
            time.sleep(0.5)
            try:
                kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
                n = sum(len(os.listdir(f"/proc/{p}/fd")) for p in [str(proc.pid), *kids])
                if not db.exists():
                    continue
                with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
                    done = con.execute("select count(*) from trials").fetchone()[0]
            except (OSError, sqlite3.Error):
                continue
            fds.append((done, n))
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    with sqlite3.connect(db) as con:
        assert con.execute("select count(*) from trials").fetchone()[0] == 160
    early = [n for done, n in fds if 16 <= done < 48]
    late = [n for done, n in fds if done >= 128]
    assert early and late, fds
    assert max(late) <= max(early) + 8, (max(early), max(late))
    children = subprocess.run(["pgrep", "-f", str(sweep)], capture_output=True, text=True).stdout.split()
    assert children == []


def test_sandbox_refuses_paths_that_escape(tmp_path, lab_net, capsys):
    import shutil

    inside = tmp_path / "scen"
    inside.mkdir()
    shutil.copy(lab_net.path, inside / "grid.net.xml")
    ok = inside / "ok.toml"
    ok.write_text('[network]\nfile = "grid.net.xml"\n[sim]\nmax_time_s = 1.0\n')
    (tmp_path / "outside.net.xml").write_text("not a network")  # stands for any file elsewhere
    escape = inside / "escape.toml"
    escape.write_text('[network]\nfile = "../outside.net.xml"\n')
    assert main(["run", str(ok), "--sandbox", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["run", str(escape), "--sandbox", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "network.file" in err and "--sandbox" in err
    # without --sandbox the same file is read, and refused for what it is
    assert main(["run", str(escape), "--quiet"]) == 2
    assert "not a readable SUMO network" in capsys.readouterr().err
