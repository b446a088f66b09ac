"""The urban canyon: buildings from OSM, the line-of-sight kernels, camera occlusion, the obstacle radio, tunnels.

Hand-made geometry (one box building) checks a blocked and a clear ray and a message lost behind the
building and delivered over it; the lab grid under one huge building (or with every edge in a tunnel)
checks that a hidden target is never seen; a hand-made OSM file checks what the import keeps, skips and
counts; Monaco (networks/osm/) imports with its buildings and runs with occlusion and the obstacle radio.
"""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.agents.radio import Radio
from cosim.world.buildings import crossing, load_buildings, sight_clear, write_box_buildings

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def box_grid(tmp_path):
    """One box building, x 10..20 m, y -5..5 m, 30 m tall, on a 1 m grid."""
    p = write_box_buildings(tmp_path / "box.buildings.npz", [(10.0, -5.0, 20.0, 5.0, 30.0)])
    return load_buildings(p).grid((-10.0, -20.0, 40.0, 20.0))


def test_a_ray_is_blocked_by_the_building_and_clear_over_it(box_grid):
    g = box_grid.args()
    assert not sight_clear(0.0, 0.0, 30.0, 0.0, 40.0, *g)  # low and oblique: through the box
    assert sight_clear(0.0, 0.0, 0.0, 0.0, 40.0, *g)  # straight up
    assert sight_clear(0.0, 0.0, 30.0, 0.0, 200.0, *g)  # steep enough to pass over the roof
    assert sight_clear(0.0, 10.0, 30.0, 10.0, 40.0, *g)  # beside the box
    walls, metres = crossing(0.0, 0.0, 20.0, 30.0, 0.0, 20.0, *g)
    assert walls == 2 and metres == pytest.approx(10.0, abs=1.0)  # in at x = 10, out at x = 20
    assert crossing(0.0, 0.0, 40.0, 30.0, 0.0, 40.0, *g) == (0, 0.0)  # above the roof


def test_the_obstacle_radio_loses_a_message_behind_the_building_and_delivers_it_over(box_grid):
    # 230 m apart: free space 13 - 47.86 - 20 log10(230) = -82.1 dBm; through the box (2 walls, 10 m
    # inside) 22 dB less, -104.1 dBm: a -90 dBm threshold loses it behind the box and keeps it over the roof
    radio = Radio(2, 1000.0, 0.0, np.random.default_rng(0), model="obstacle", grid=box_grid,
                  params={"rx_threshold_dbm": -90.0})
    pmfs = np.full((2, 3), 1 / 3)
    behind = np.array([[-100.0, 0.0, 20.0], [130.0, 0.0, 20.0]])
    d, _ = radio.deliver(behind, pmfs)
    assert not d.any() and radio.messages_lost.tolist() == [1, 1]
    assert radio.margin[0, 1] == pytest.approx(-104.1 + 90.0, abs=0.6)
    d, _ = radio.deliver(behind + [0.0, 0.0, 20.0], pmfs)
    assert d[0, 1] and d[1, 0] and radio.messages_lost.tolist() == [1, 1]
    assert radio.margin[0, 1] == pytest.approx(-82.1 + 90.0, abs=0.1)
    assert radio.messages_sent.tolist() == [2, 2]  # every attempt within the radius counts as sent
    assert radio.links(behind) == [] and radio.links(behind + [0.0, 0.0, 20.0]) == [(0, 1)]
    disk = Radio(2, 1000.0, 0.0, np.random.default_rng(0))
    assert disk.deliver(behind, pmfs)[0][0, 1]  # the disk model ignores buildings


def _lab(tmp_path, boxes, tunnel_all=False, extra=()):
    from cosim.world.cache import resolve_network
    from cosim.world.network import load_network

    net = load_network(resolve_network("lab_grid"))
    p = write_box_buildings(tmp_path / "lab.buildings.npz", boxes, tuple(net.edge_ids) if tunnel_all else ())
    return cosim.load_scenario(None, ["sim.max_time_s=30", f'network.buildings="{p}"', *extra])


def test_a_target_hidden_by_a_building_or_a_tunnel_is_never_seen(tmp_path):
    ref = cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=30"]), 1)
    assert ref["status"] == "captured"  # seen without occlusion
    x0, y0, x1, y1 = -1000.0, -1000.0, 1000.0, 1000.0
    hidden = cosim.run_trial(_lab(tmp_path, [(x0, y0, x1, y1, 1000.0)], extra=["camera.occlusion=true"]), 1)
    assert hidden["status"] == "censored"
    assert all(a["detections"] == a["false_positives"] for a in hidden["agents"])
    assert hidden["canyon"]["visible_road_m_per_frame"] == 0.0 and hidden["canyon"]["road_in_footprint_m_per_frame"] > 10
    tunnel = cosim.run_trial(_lab(tmp_path, [], tunnel_all=True, extra=["camera.occlusion=true"]), 1)
    assert tunnel["status"] == "censored" and tunnel["canyon"]["visible_share"] == 0.0
    # a building that hides nothing changes nothing: the same draws, the same trial as without occlusion
    far = cosim.run_trial(_lab(tmp_path, [(5000.0, 5000.0, 5010.0, 5010.0, 10.0)], extra=["camera.occlusion=true"]), 1)
    assert far["acquisition_time_s"] == ref["acquisition_time_s"]
    assert [a["distance_m"] for a in far["agents"]] == [a["distance_m"] for a in ref["agents"]]
    assert far["canyon"]["visible_share"] == 1.0


def test_particles_in_a_tunnel_are_outside_the_footprint_for_the_filter(tmp_path):
    from cosim.belief.particles import ParticleBank
    from cosim.world.cache import resolve_network
    from cosim.world.network import load_network

    net = load_network(resolve_network("lab_grid"))
    mid = net.positions(np.arange(net.n_edges), net.length / 2)
    far = int(np.argmax(np.hypot(*(mid - mid[0]).T)))
    b = load_buildings(write_box_buildings(tmp_path / "t.npz", [], (net.edge_ids[0],)))
    lk = (np.full(1, 0.95), np.full(1, 0.01))  # a detection: particles inside gain 95 x
    shares = []
    for hidden in (np.zeros(net.n_edges, bool), b.hidden_edges(net)):
        bank = ParticleBank(net, 1, 10, max_speed_mps=1.0, rng=np.random.default_rng(0))
        bank.set_sight(b.grid(net.bbox), hidden, 20.0)
        bank.edge[0] = [0] * 5 + [far] * 5
        bank.s[0] = net.length[bank.edge[0]] / 2
        bank.w[:] = 0.1
        bank.observe(lk, mid[:1], np.zeros(1), 5.0, 5.0, np.full(1, 20.0))  # the camera above edge 0's middle
        shares.append(bank.w[0, :5].sum())
    assert shares[0] == pytest.approx(0.95 / 0.96)  # seen: the detection pulls the mass onto edge 0
    assert shares[1] == pytest.approx(0.5)  # in a tunnel: both groups are "outside", nothing moves


def test_occlusion_or_the_obstacle_radio_without_buildings_is_exit_2():
    for key in ("camera.occlusion=true", "comms.model=obstacle"):
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--set", key, "--quiet"], capture_output=True,
                              text=True, timeout=120)
        name = key.split("=")[0]
        assert proc.returncode == 2 and name in proc.stderr and "has none" in proc.stderr, proc.stderr
        assert "--no-buildings" in proc.stderr and proc.stderr.count("\n") == 1


OSM = """<?xml version='1.0' encoding='UTF-8'?>
<osm version="0.6">
{nodes}
  <way id="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/><tag k="building" v="yes"/><tag k="height" v="12 m"/></way>
  <way id="2"><nd ref="5"/><nd ref="6"/><nd ref="7"/><nd ref="8"/><nd ref="5"/><tag k="building" v="yes"/><tag k="building:levels" v="4"/></way>
  <way id="3"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="1"/><tag k="building" v="yes"/><tag k="height" v="tall"/></way>
  <way id="4"><nd ref="1"/><nd ref="2"/><nd ref="1"/><tag k="building" v="yes"/></way>
  <way id="5"><nd ref="1"/><nd ref="3"/><nd ref="2"/><nd ref="4"/><nd ref="1"/><tag k="building" v="yes"/></way>
  <way id="6"><nd ref="9"/><nd ref="10"/><nd ref="11"/></way>
  <way id="7"><nd ref="11"/><nd ref="12"/><nd ref="9"/></way>
  <way id="8"><nd ref="13"/><nd ref="14"/><nd ref="15"/><nd ref="13"/></way>
  <way id="9"><nd ref="1"/><nd ref="5"/><tag k="highway" v="primary"/><tag k="tunnel" v="yes"/></way>
  <relation id="50"><member type="way" ref="6" role="outer"/><member type="way" ref="7" role="outer"/><member type="way" ref="8" role="inner"/><tag k="type" v="multipolygon"/><tag k="building" v="yes"/></relation>
</osm>
"""


def test_buildings_import_keeps_skips_and_counts(tmp_path, west_oakland):
    from cosim.osm.buildings import extract_buildings
    from cosim.world.network import load_network

    net = load_network(west_oakland.net_path)
    lat0, lon0 = 37.8075, -122.3005
    pts = {1: (0, 0), 2: (0, 2), 3: (2, 2), 4: (2, 0), 5: (4, 0), 6: (4, 2), 7: (6, 2), 8: (6, 0),
           9: (10, 0), 10: (10, 6), 11: (16, 6), 12: (16, 0), 13: (12, 2), 14: (12, 4), 15: (14, 3)}
    nodes = "\n".join(f'  <node id="{k}" lat="{lat0 + dy * 1e-4:.7f}" lon="{lon0 + dx * 1e-4:.7f}"/>'
                      for k, (dx, dy) in pts.items())
    f = tmp_path / "b.osm.xml.gz"
    with gzip.open(f, "wt") as fh:
        fh.write(OSM.format(nodes=nodes))
    arrays, counts = extract_buildings(f, net)
    assert counts["found"] == 6 and counts["kept"] == 3
    assert counts["skipped_bad_height"] == 1 and counts["skipped_few_points"] == 1
    assert counts["skipped_self_intersecting"] == 1
    assert counts["with_height"] == 1 and counts["with_levels"] == 1 and counts["height_unknown"] == 1
    h = arrays["height"]
    assert h[0] == 12.0 and h[1] == 12.0 and np.isnan(h[2])  # 4 levels x 3 m; the relation has no height
    assert arrays["poly_ptr"].tolist() == [0, 1, 2, 4]  # the relation: outline (two ways joined) + its hole
    assert counts["tunnel_ways"] == 1 and arrays["osm_id"].tolist() == [1, 2, -50]
    x, y = net.lonlat_to_xy(lon0, lat0)
    assert np.allclose(arrays["ring_xy"][0], [x, y])  # network metres, the net's projection
    b = load_buildings(_save(tmp_path, arrays), default_height_m=7.5)
    assert b.height.tolist() == [12.0, 12.0, 7.5]


def _save(tmp_path, arrays):
    from cosim.osm.buildings import write_buildings

    return write_buildings(tmp_path / "x.buildings.npz", arrays)


def test_monaco_imports_with_its_buildings_and_runs_in_the_canyon(monaco, tmp_path):
    meta = monaco.meta
    b = meta["buildings"]
    assert b["file"] == "monaco.buildings.npz" and b["kept"] >= 400 and b["tunnel_edges"] >= 10
    assert meta["search_area"]["edges_inside"] >= 150
    rrd = tmp_path / "canyon.rrd"
    sc = cosim.load_scenario(ROOT / "scenarios" / "monaco_canyon.toml",
                             ["camera.occlusion=true", "comms.model=obstacle", "sim.max_time_s=20"])
    s = cosim.run_trial(sc, 2, rrd=str(rrd))
    c = s["canyon"]
    assert 0.3 < c["visible_share"] < 1.0 and 0.0 < c["link_uptime"] <= 1.0
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(rrd)], capture_output=True, text=True,
                         timeout=120)
    assert "/world/buildings" in out.stdout and "/map/buildings" in out.stdout
    assert "/scalars/visible_road" in out.stdout  # the visible road under each footprint, a time series
    assert any("/world/comms" in ln and "LineStrips3D:colors" in ln and "strips" in ln for ln in out.stdout.splitlines())
    json.dumps(s, allow_nan=False)


def test_the_obstacle_radio_with_no_pair_within_its_radius_runs(tmp_path):
    """A comms tick at which no two UAVs are within the radius (the radio measures no margin then) is not an
    error: it counts no pair for the link up-time (this failed the trial at its first comms tick before)."""
    far = [(5000.0, 5000.0, 5010.0, 5010.0, 10.0)]
    s = cosim.run_trial(_lab(tmp_path, far, extra=["comms.model=obstacle", "comms.radius_m=5.0"]), 2)
    assert s["status"] in ("captured", "censored"), s["error"]
    assert s["sim_time_s"] > 0.25 and s["canyon"]["link_uptime"] in (None, 1.0)
    wide = cosim.run_trial(_lab(tmp_path, far, extra=["comms.model=obstacle", "comms.radius_frac=1.0"]), 2)
    assert wide["canyon"]["link_uptime"] == 1.0 and all(a["messages_sent"] > 0 for a in wide["agents"])


def test_the_filters_know_the_buildings_in_a_trial(tmp_path):
    """With camera occlusion on and every road in a tunnel, no camera sees any particle: every frame weighs
    every particle alike, so the filters never resample (without occlusion they do)."""
    sc = _lab(tmp_path, [], tunnel_all=True, extra=["camera.occlusion=true", "sim.max_time_s=20"])
    with cosim.Simulation(sc, 3) as sim:
        s = sim.run()
        assert sim.parts.backend.bank.sight[0] is not None
    assert s["status"] == "censored" and sum(a["resamples"] for a in s["agents"]) == 0
    seen = cosim.run_trial(_lab(tmp_path, [], extra=["sim.max_time_s=20"]), 3)
    assert sum(a["resamples"] for a in seen["agents"]) > 0
