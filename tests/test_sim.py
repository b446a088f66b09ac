"""Whole trials on real SUMO: acquisition, determinism, recordings, and that the filter matters."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from cosim.config.scenario import load_scenario
from cosim import run_trial
from cosim.engine import TrialRunner, make_streams

ROOT = Path(__file__).resolve().parents[1]


def strip_timing(summary):
    s = dict(summary)
    s.pop("timing")
    return s


@pytest.fixture(scope="module")
def runner():
    with TrialRunner() as r:
        yield r


def test_lab_grid_trial_reaches_acquisition(runner):
    sc = load_scenario(ROOT / "scenarios" / "lab_grid.toml")
    s = runner.run(sc, seed=1)
    assert s["status"] == "captured" and s["captured"]
    assert 0 < s["acquisition_time_s"] <= sc.sim.max_time_s
    assert s["steps"] == round(s["sim_time_s"] / sc.sim.dt)
    assert s["captured_by"] in (0, 1)
    assert len(s["agents"]) == 2
    for a in s["agents"]:
        assert a["distance_m"] > 0
        assert a["bytes_sent"] >= 32 * a["messages_sent"]  # a 32-byte header per message at least
    # two UAVs, no loss: whenever they are in range both send, so both count the same messages
    assert s["agents"][0]["messages_sent"] == s["agents"][1]["messages_sent"]
    assert set(s["versions"]) >= {"cosim", "sumo", "numpy", "rerun-sdk"}
    assert s["config"]["camera"]["alpha"] == 0.0247
    json.dumps(s, allow_nan=False)  # no NaN reaches a summary


def test_same_seed_same_summary_and_different_seeds_differ(runner):
    sc = load_scenario(None, ["agents.count=3", "comms.radius_frac=1.0", "sim.max_time_s=120"])
    a = strip_timing(runner.run(sc, seed=4))
    b = strip_timing(runner.run(sc, seed=4))
    runner.close()  # libsumo: one simulation per process
    fresh = strip_timing(run_trial(sc, seed=4))  # a new SUMO start gives the same as a reloaded one
    assert a == b == fresh
    c = strip_timing(runner.run(sc, seed=5))
    assert c != a
    d = strip_timing(runner.run(sc, seed=4, agent_seed=99))
    assert d != a and d["seed"] == 4 and d["agent_seed"] == 99


def test_world_and_agent_streams_are_independent():
    s1 = make_streams(1, 2, 3)
    s2 = make_streams(1, 3, 3)
    assert s1.target.random() == s2.target.random()  # same world seed: same target
    assert s1.sumo_seed == s2.sumo_seed
    assert s1.camera.random() != s2.camera.random()


def test_comms_radius_zero_means_no_messages(runner):
    sc = load_scenario(None, ["agents.count=2", "comms.radius_m=0", "sim.max_time_s=60", "camera.enabled=false"])
    s = runner.run(sc, seed=2)
    assert s["status"] == "censored" and s["acquisition_time_s"] is None
    assert all(a["messages_sent"] == 0 and a["fusions"] == 0 for a in s["agents"])
    sc = load_scenario(None, ["agents.count=2", "comms.radius_frac=1.0", "sim.max_time_s=60", "camera.enabled=false"])
    s = runner.run(sc, seed=2)
    # 4 Hz, every tick in range: one message each way per tick
    assert all(a["messages_sent"] == 240 and a["fusions"] == 240 for a in s["agents"])
    assert all(a["bytes_sent"] > 240 * 32 for a in s["agents"])


@pytest.mark.parametrize("tick_hz", [4.0, 20.0])
def test_recorder_does_not_change_the_run(runner, tmp_path, tick_hz):
    """Also when the recorder reads the target's pose more often than the camera (20 Hz: every tick)."""
    sc = load_scenario(None, ["sim.max_time_s=60", f"viz.tick_rate_hz={tick_hz}", "agents.count=3",
                              "target.max_speed_mps=14"])
    plain = strip_timing(runner.run(sc, seed=3))
    rrd = tmp_path / "sub" / "run.rrd"
    recorded = strip_timing(run_trial(sc, 3, rrd=str(rrd), runner=runner))
    assert plain == recorded
    assert rrd.exists() and rrd.stat().st_size > 1000
    assert not list(rrd.parent.glob("*.part"))


def _rerun():
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


def test_rrd_from_a_trial_verifies_and_holds_the_entities(tmp_path):
    rrd = tmp_path / "trial.rrd"
    summary = tmp_path / "out" / "s.json"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--seed", "1", "--set", "sim.max_time_s=30",
                           "--set", "camera.enabled=false", "--rrd", str(rrd), "--summary", str(summary), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(summary.read_text())["status"] == "censored"
    v = subprocess.run([_rerun(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    out = subprocess.run([_rerun(), "rrd", "print", "-v", str(rrd)], capture_output=True, text=True, timeout=120).stdout
    for entity in ("/world/map/roads", "/world/target", "/world/uav/0", "/world/uav/1/footprint",
                   "/world/uav/0/path", "/world/uav/0/particles", "/world/uav/1/pmf", "/world/comms",
                   "/scalars/entropy", "/scalars/true_edge_mass", "/scalars/disagreement"):
        assert entity in out, entity
    assert " - /map/" not in out  # the lab grid is no place on Earth: no world map (/world/map/roads is 3D)


def acquisition_times(runner, kind, seeds, extra):
    times = []
    for seed in seeds:
        sc = load_scenario(None, [f"planner.kind={kind}"] + extra)
        s = runner.run(sc, seed=seed)
        assert s["status"] in ("captured", "censored"), s["error"]
        times.append(s["acquisition_time_s"] if s["captured"] else sc.sim.max_time_s)
    return np.array(times)


def test_the_filter_matters(runner):
    """On a map where search takes minutes, the MI planner (particle filter + eq. 37-39) finds the
    target significantly faster than the paper's random search (paired by seed, one-tailed Wilcoxon
    signed-rank test at 5 %).

    One UAV (paper settings: α = 0.01, β = 0.05, 10 m/s, target <= 4 m/s) on the built-in grid6
    (6 x 6 junctions, 100 m blocks), so it runs without any OSM data. With two or more UAVs on these
    grids the difference is small and not significant in our measurements (docs/results.md); with
    fusion, on the imported city, see tests/test_city.py::test_mi_planner_with_fusion_beats_random_search_on_the_city.
    """
    extra = ["network.name=grid6", "agents.count=1", "camera.alpha=0.01", "camera.beta=0.05",
             "agents.speed_mps=10", "target.max_speed_mps=4", "sim.max_time_s=600"]
    # The same seed is the same car for both planners (common random numbers), so the trials pair: 28 paired
    # seeds give p = 0.0033 (signed-rank) where the unpaired rank-sum test needed 48 (p = 0.0015; with 24 it
    # was at the mercy of the random streams: 0.0002 before the filter's draws were reordered, 0.07 after).
    # docs/results.md has the 48 (medians 296 vs 517 s); the first 28 of them are these. Censored at 600 s:
    # every trial is the same up to 600 s as at the default 900 s, and both medians lie below it.
    seeds = range(1000, 1028)
    mi = acquisition_times(runner, "mi", seeds, extra)
    rnd = acquisition_times(runner, "random", seeds, extra)
    assert np.median(mi) > 60  # search takes minutes, not seconds
    d = rnd - mi
    p = stats.wilcoxon(d[d != 0], alternative="greater").pvalue
    assert p < 0.05, (np.median(mi), np.median(rnd), p)
    assert np.median(mi) < np.median(rnd)
    # the numbers docs/results.md quotes (exact for these seeds until a change of random streams)
    assert (np.median(mi), np.median(rnd)) == (341.375, 551.25) and p == pytest.approx(0.0033446, rel=1e-4), \
        (np.median(mi), np.median(rnd), p)


def test_background_traffic_from_random_trips(runner):
    sc = load_scenario(None, ["traffic.background_vehicles=5", "sim.max_time_s=60", "camera.enabled=false"])
    a = runner.run(sc, seed=6)
    b = runner.run(sc, seed=6)
    assert a["status"] == "censored" and a["target_reinsertions"] == 0
    a.pop("timing")
    b.pop("timing")
    assert a == b  # randomTrips is seeded from the world seed
    assert not Path("routes.rou.xml").exists()  # nothing written into the current folder


def test_the_loop_compiles_nothing_the_set_up_did_not(tmp_path):
    """Every numba kernel the loop calls is compiled (or loaded from the cache) at start-up with the
    loop's argument types: whole trials (camera on and off, joint fusion, a recording) add no
    signature to any kernel after the start-up compilation."""
    code = r"""
import numba, json
from cosim.belief import particles as filter
from cosim.belief import fusion
from cosim.agents import camera as sensing
from cosim.agents import uav
from cosim.world.cache import resolve_network
from cosim.world.network import load_network
from cosim.config.scenario import load_scenario
from cosim.engine import TrialRunner
from cosim.viz import RecorderObserver
def counts():
    return {f"{m.__name__}.{k}": len(v.signatures) for m in (filter, fusion, sensing, uav)
            for k, v in vars(m).items() if isinstance(v, numba.core.registry.CPUDispatcher)}
filter.compile_kernels(load_network(resolve_network("lab_grid")))
uav.compile_kernels(load_network(resolve_network("lab_grid"))); sensing.compile_kernels(); fusion.compile_kernels()
before = counts()
with TrialRunner() as r:
    r.run(load_scenario(None, ["sim.max_time_s=60"]), seed=3, observers=[RecorderObserver(%r)])
    r.run(load_scenario(None, ["sim.max_time_s=20", "camera.enabled=false"]), seed=4)
    r.run(load_scenario(None, ["sim.max_time_s=20", "comms.fusion=joint"]), seed=5)
print(json.dumps([before, counts()]))
""" % str(tmp_path / "t.rrd")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    before, after = json.loads(res.stdout.strip().splitlines()[-1])
    assert before["cosim.belief.particles.frame"] == 1 and before["cosim.belief.fusion._fuse_inboxes"] == 1
    assert after == before, {k: (before.get(k), v) for k, v in after.items() if before.get(k) != v}
