"""A whole trial on a real imported city, with a geo-referenced recording (issue: real cities)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.config.scenario import load_scenario
from cosim import run_trial

REPO = Path(__file__).resolve().parents[1]


def _rerun() -> str:
    exe = Path(sys.executable).parent / "rerun"
    return str(exe) if exe.exists() else "rerun"


def test_paper_scenario_on_aguascalientes_captures_with_geo_recording(aguascalientes_downtown, tmp_path):
    rrd = tmp_path / "ags.rrd"
    summary = tmp_path / "ags.json"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(REPO / "scenarios" / "aguascalientes_paper.toml"),
                           "--seed", "3", "--rrd", str(rrd), "--summary", str(summary), "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(summary.read_text())
    assert s["status"] == "captured" and s["acquisition_time_s"] > 0
    assert s["config"]["network"]["name"] == "aguascalientes_downtown"
    assert len(s["agents"]) == 4
    # map size is the search area's diagonal (the 800 x 500 m box), not the network's with its margin
    x0, y0, x1, y1 = aguascalientes_downtown.meta["search_area"]["bbox_xy"]
    assert s["map_size_m"] == pytest.approx(math.hypot(x1 - x0, y1 - y0), rel=1e-6)
    assert 900 < s["map_size_m"] < 1000 < math.hypot(*aguascalientes_downtown.meta["extent_m"])
    # the comm radius is the whole map: every UAV hears every other at every comms tick
    assert s["comm_radius_m"] == pytest.approx(s["map_size_m"])
    assert subprocess.run([_rerun(), "rrd", "verify", str(rrd)], capture_output=True, timeout=120).returncode == 0
    out = subprocess.run([_rerun(), "rrd", "print", "-vvv", str(rrd)], capture_output=True, text=True,
                         timeout=120).stdout
    for entity in ("/map/roads", "/map/uavs", "/map/target", "/map/footprints", "/world/map/roads"):
        assert entity in out, entity
    assert "GeoLineStrings" in out and "GeoPoints" in out
    assert re.search(r"┆ \[Map\]\s+┆", out), "no map view in the blueprint"
    assert re.search(r"┆ \[3D\]\s+┆", out), "no 3D view in the blueprint"


def test_downtown_search_area_holds_the_start_the_prior_and_the_uavs(aguascalientes_downtown):
    """The downtown recipe's box is the search area: at least 200 directed edges and 10 km of road inside;
    the target starts on it, every filter's prior lies on it, the UAVs start at its corners; the target and
    the particles may then drive through the margin."""
    import numpy as np

    import cosim

    meta = aguascalientes_downtown.meta["search_area"]
    assert meta["edges_inside"] >= 200 and meta["length_inside_m"] >= 10_000
    sc = load_scenario(REPO / "scenarios" / "aguascalientes_paper.toml", ["sim.max_time_s=60"])
    for seed in range(4):
        with cosim.Simulation(sc, seed) as sim:
            st = sim.reset()
            net = sim.net
            assert net.in_area.sum() == meta["edges_inside"] and not net.in_area.all()
            assert net.in_area[st.target_edge]
            assert net.in_area[st.particles.edge].all()
            x0, y0, x1, y1 = net.area_bbox
            corners = np.array([[x0, y0], [x1, y1], [x0, y1], [x1, y0]])
            d = np.hypot(*(st.uav_xyz[:, None, :2] - corners[None]).transpose(2, 0, 1)).min(axis=1)
            assert (d < 120).all(), d  # above the junction nearest each corner of the search area
            sim.step(20 * 60)  # a minute: refresh and motion reach the margin
            assert not net.in_area[st.particles.edge].all()


def test_city_trials_are_deterministic(aguascalientes_centro):
    sc = load_scenario(REPO / "scenarios" / "aguascalientes_paper.toml",
                       ["sim.max_time_s=60", "agents.count=2", "network.name=aguascalientes_centro"])
    a = run_trial(sc, seed=8)
    b = run_trial(sc, seed=8)
    a.pop("timing")
    b.pop("timing")
    assert a == b


@pytest.mark.parametrize("per_read", [1, 5])
@pytest.mark.parametrize("recipe", ["aguascalientes_centro", "aguascalientes_full"])
def test_target_never_leaves_a_real_city(recipe, per_read, request):
    """OSM nets have edges shorter than one step's travel (0.2 m), and SUMO lanes much shorter than
    our junction-to-junction edges: the target must cross them and keep going along a valid
    successor chain, never vanishing from SUMO, also when its pose is read (and its route kept up)
    only every 5 steps, as the run loop does."""
    import numpy as np

    from cosim.world.network import load_network
    from cosim.world.traffic import Traffic

    net = load_network(request.getfixturevalue(recipe).net_path)  # imported once per session (conftest)
    for seed in range(6):
        with Traffic(net, 0.05) as tr:
            tr.keep_sequence = True
            tr.lookahead_s = 0.05 * per_read
            tr.start(seed=seed, rng=np.random.default_rng(seed), max_speed_mps=13.0)
            for _ in range(12_000 // per_read):  # 10 simulated minutes
                tr.advance(per_read)
            seq = tr.edge_sequence
            assert tr.reinsertions == 0
            assert len(seq) > 10
            assert all(b in net.successors(a) for a, b in zip(seq, seq[1:]))


def test_the_trial_whose_target_once_reached_its_route_end(aguascalientes_full):
    """A 300 s trial on aguascalientes_full where the first version of batched SUMO steps kept the
    route by the edge the car was seen on: every read near 298 s fell on junctions around edges whose
    SUMO lanes are far shorter than our junction-to-junction edges, the car drove off the end of its
    route and was reinserted. The route is kept by SUMO's route index now."""
    sc = load_scenario(REPO / "scenarios" / "aguascalientes_paper.toml",
                       ["network.name=aguascalientes_full", "sim.max_time_s=300", "camera.enabled=false"])
    s = run_trial(sc, seed=0)
    assert s["status"] == "censored" and s["sim_time_s"] == pytest.approx(300)
    assert s["target_reinsertions"] == 0


def test_mi_planner_with_fusion_beats_random_search_on_the_city(aguascalientes_centro):
    """The paper's claim on the stand-in city: two UAVs with the MI planner and full-radius fusion
    (A2D100P3 of sweeps/paper_fig7.toml) acquire the target significantly faster than the random
    search of the same team (A2Rand): the first 60 of the study's trials (master seed 2017, common world
    seeds), paired by trial, one-tailed Wilcoxon signed-rank at 5 % (p = 0.0006 since the filters have
    one stream per UAV and the fold runs in square-root space; 0.002 before; all 120 pairs: docs/results.md). 25 of the 120 pairs are
    ties: on this map 19 of the 28 junctions have one out-edge, so both teams often fly the same path."""
    import numpy as np
    from scipy import stats

    from cosim.engine import TrialRunner
    from cosim.study.sweep import agent_seed, load_sweep, world_seed

    sw = load_sweep(REPO / "sweeps" / "paper_fig7.toml", ["network.name=aguascalientes_centro"])
    times = {}
    with TrialRunner() as runner:
        for name in ("A2D100P3", "A2Rand"):
            sc = sw.scenario(name)
            out = []
            for k in range(60):
                s = runner.run(sc, seed=world_seed(sw.seed, k), agent_seed=agent_seed(sw.seed, k, name))
                assert s["status"] in ("captured", "censored"), s["error"]
                out.append(s["acquisition_time_s"] if s["captured"] else sc.sim.max_time_s)
            times[name] = np.array(out)
    mi, rnd = times["A2D100P3"], times["A2Rand"]
    assert np.median(rnd) > 60  # the random team needs minutes
    d = rnd - mi
    p = stats.wilcoxon(d[d != 0], alternative="greater").pvalue
    assert p < 0.05, (np.median(mi), np.median(rnd), p)
    # the numbers the docstring states (same seeds, same summary: they are exact until a change of streams)
    assert (np.median(mi), np.median(rnd)) == (56.25, 135.125) and p == pytest.approx(0.00062330, rel=1e-4), (np.median(mi), np.median(rnd), p)
