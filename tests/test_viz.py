"""Tests of the Rerun recorder (cosim/viz.py) on real files of the real lab grid, read back with the
``rerun`` CLI (``rrd verify`` / ``rrd print``): rerun 0.41 has no Python reader any more."""

from __future__ import annotations

import dataclasses
import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.viz.recorder import Recorder, pmf_colors, subsample_indices, uav_color, weight_colors

U = 3


# ----------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def net(tmp_path_factory):
    old = os.environ.get("COSIM_CACHE")
    os.environ["COSIM_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    try:
        from cosim.world.cache import resolve_network
        from cosim.world.network import load_network

        yield load_network(resolve_network("lab_grid"))
    finally:
        if old is None:
            os.environ.pop("COSIM_CACHE", None)
        else:
            os.environ["COSIM_CACHE"] = old


@pytest.fixture(scope="module")
def rerun_cli() -> str:
    exe = Path(sys.executable).parent / "rerun"
    if exe.exists():
        return str(exe)
    found = shutil.which("rerun")
    if not found:
        pytest.fail("the rerun CLI (from rerun-sdk) is not installed beside the interpreter nor on PATH")
    return found


def _run(cli: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([cli, *args], capture_output=True, text=True, timeout=60)


def _entities(cli: str, path: Path) -> set[str]:
    out = _run(cli, "rrd", "print", "-v", str(path))
    assert out.returncode == 0, out.stderr
    return set(re.findall(r"^Chunk\(\S+\) with \d+ rows \([^)]*\) - (\S+) - ", out.stdout, flags=re.M))


class SyntheticTrial:
    """Realistic-looking state on the grid: a target driving along edges, UAVs circling, particles
    around the target, at the caller's rates (ticks 4 Hz, particles/pmf/scalars 1 Hz)."""

    def __init__(self, net, n_uavs: int = U, n_particles: int = 4000, seed: int = 7):
        self.net = net
        self.U = n_uavs
        self.N = n_particles
        self.rng = np.random.default_rng(seed)
        self.route = [0] + [int(net.successors(0)[0])]
        while len(self.route) < 12:
            self.route.append(int(net.successors(self.route[-1])[0]))

    def target(self, t: float):
        net = self.net
        s = 8.0 * t
        k = 0
        while s > net.length[self.route[k]] and k < len(self.route) - 1:
            s -= net.length[self.route[k]]
            k += 1
        e = self.route[k]
        xy = net.positions(np.array([e]), np.array([s]))[0]
        ahead = net.positions(np.array([e]), np.array([s + 1.0]))[0]
        return e, xy, float(np.arctan2(*(ahead - xy)[::-1]))

    def tick(self, t: float):
        x0, y0, x1, y1 = self.net.bbox
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        ang = 0.2 * t + 2 * np.pi * np.arange(self.U) / self.U
        uav = np.column_stack([c[0] + 40 * np.cos(ang), c[1] + 40 * np.sin(ang), np.full(self.U, 20.0)])
        half = np.array([[-8, -6], [8, -6], [8, 6], [-8, 6]], dtype=float)
        fp = uav[:, None, :2] + half[None]
        links = [(i, j) for i in range(self.U) for j in range(i + 1, self.U)
                 if np.hypot(*(uav[i, :2] - uav[j, :2])) < 70.0]
        return uav, fp, links

    def belief(self, t: float):
        net = self.net
        e_true, _, _ = self.target(t)
        out = []
        for _ in range(self.U):
            near = self.rng.random(self.N) < 0.6
            e = np.where(near, e_true, self.rng.integers(0, net.n_edges, self.N)).astype(np.int32)
            s = self.rng.uniform(0, net.length[e])
            w = self.rng.random(self.N)
            w /= w.sum()
            pmf = np.bincount(e, weights=w, minlength=net.n_edges)
            out.append((net.positions(e, s), w, pmf))
        return e_true, out

    def run(self, rec: Recorder, seconds: float, tick_hz: float = 4.0, belief_hz: float = 1.0):
        rec.log_map()
        n_ticks = int(round(seconds * tick_hz))
        every = int(round(tick_hz / belief_hz))
        for k in range(n_ticks + 1):
            t = k / tick_hz
            _, txy, heading = self.target(t)
            uav, fp, links = self.tick(t)
            rec.log_tick(t, target_xy=txy, target_heading=heading, uav_xyz=uav, footprints=fp, links=links)
            if k % every == 0:
                e_true, beliefs = self.belief(t)
                ent, mass = [], []
                for i, (xy, w, pmf) in enumerate(beliefs):
                    rec.log_particles(t, i, xy, w)
                    rec.log_pmf(t, i, pmf)
                    nz = pmf[pmf > 0]
                    ent.append(float(-(nz * np.log(nz)).sum()))
                    mass.append(float(pmf[e_true]))
                    if k % (4 * every) == 0:
                        rec.log_paths(t, i, self.route[:4])
                rec.log_scalars(t, entropy=ent, true_edge_mass=mass, disagreement=float(np.std(mass)))
                rec.log_event(t, f"fusion at t={t:.1f}s", "INFO")
        rec.log_event(seconds, "target detected by uav 0", "WARN")


@pytest.fixture(scope="module")
def recording(net, tmp_path_factory) -> Path:
    """A few seconds of a 3-UAV trial, written to a path whose parent folders do not exist yet; with the map
    view of a geo-referenced city (the lab grid's anchor gives it lon/lat)."""
    path = tmp_path_factory.mktemp("rec") / "runs" / "trial_0" / "viz.rrd"
    with Recorder(net, n_uavs=U, rrd_path=path, recording_id="test-viz", geo=True) as rec:
        SyntheticTrial(net).run(rec, seconds=4.0)
    return path


# -------------------------------------------------------------------- files
def test_file_verifies(recording, rerun_cli):
    out = _run(rerun_cli, "rrd", "verify", str(recording))
    assert out.returncode == 0, out.stdout + out.stderr


def test_only_final_file_after_close(recording):
    assert recording.is_file() and recording.stat().st_size > 0
    assert [p.name for p in recording.parent.iterdir()] == [recording.name]  # no .part leftover


def test_expected_entities(recording, rerun_cli):
    ents = _entities(rerun_cli, recording)
    expected = {"/world", "/world/map/roads", "/world/target", "/world/comms",
                "/map/roads", "/map/target", "/map/uavs", "/map/footprints",
                "/scalars/entropy", "/scalars/true_edge_mass", "/scalars/disagreement", "/events"}
    for i in range(U):
        expected |= {f"/world/uav/{i}", f"/world/uav/{i}/footprint", f"/world/uav/{i}/particles",
                     f"/world/uav/{i}/pmf", f"/world/uav/{i}/path"}
    missing = expected - ents
    assert not missing, f"missing entities: {sorted(missing)}"
    assert f"/world/uav/{U}" not in ents


def test_archetypes_and_blueprint(recording, rerun_cli):
    out = _run(rerun_cli, "rrd", "print", "-v", str(recording))
    assert out.returncode == 0, out.stderr
    for col in ("/map/uavs@GeoPoints:positions", "/map/roads@GeoLineStrings:line_strings",
                "/map/footprints@GeoLineStrings:line_strings", "/world/uav/0/pmf@LineStrips3D:colors",
                "/world/uav/0/particles@Points3D:positions", "/scalars/entropy@Scalars:scalars",
                "/events@TextLog:text", "/world/target@Boxes3D:rotation_axis_angles",
                # the map view draws no text: its points are labelled through class ids ("target", "uav i")
                "/map@AnnotationContext:context", "/map/target@GeoPoints:class_ids", "/map/uavs@GeoPoints:class_ids",
                "/world/uav/0@Boxes3D:labels"):
        assert col in out.stdout, col
    # the target's label sat under the label of the UAV above it: the one red box has none
    assert "/world/target@Boxes3D:labels" not in out.stdout
    out = _run(rerun_cli, "rrd", "print", "-vvv", str(recording))
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "index_name: sim_time" in text
    # the blueprint store: a map view, a 3D view, time series and the text log
    assert "StoreId(Blueprint" in text or "Blueprint," in text
    assert "ViewBlueprint:class_identifier" in text
    for view in ("Map", "3D", "TimeSeries", "TextLog"):  # class identifiers (display names differ)
        assert re.search(rf"┆ \[{view}\]\s+┆", text), f"no {view} view in the blueprint"


def test_caller_raising_leaves_no_file(net, tmp_path):
    path = tmp_path / "out" / "crash.rrd"
    sim = SyntheticTrial(net, n_uavs=2, n_particles=500)
    with pytest.raises(RuntimeError, match="boom"):
        with Recorder(net, n_uavs=2, rrd_path=path) as rec:
            sim.run(rec, seconds=1.0)
            raise RuntimeError("boom")
    assert not path.exists()
    assert list(path.parent.iterdir()) == []  # the temporary file is gone too
    assert rec.closed
    rec.close()  # harmless after an abort
    assert not path.exists()


def test_file_appears_only_on_close(net, tmp_path, rerun_cli):
    path = tmp_path / "live.rrd"
    rec = Recorder(net, n_uavs=1, rrd_path=path)
    rec.log_map()
    rec.log_event(0.0, "hello")
    assert not path.exists()
    parts = list(tmp_path.iterdir())
    assert len(parts) == 1 and parts[0].name.endswith(".part") and parts[0].name.startswith(".live.rrd.")
    rec.close()
    rec.close()  # idempotent
    assert [p.name for p in tmp_path.iterdir()] == ["live.rrd"]
    # finalized while this process is still alive: verifies with its footer
    out = _run(rerun_cli, "rrd", "verify", str(path))
    assert out.returncode == 0, out.stdout + out.stderr
    with pytest.raises(RuntimeError):
        rec.log_event(1.0, "too late")


def test_needs_a_destination(net):
    with pytest.raises(ValueError):
        Recorder(net, n_uavs=2)
    with pytest.raises(ValueError):
        Recorder(net, n_uavs=0, rrd_path="/nonexistent/never.rrd")


@pytest.mark.parametrize("how", ["built-in grid", "no projection"])
def test_network_without_geo_reference_has_no_map(net, tmp_path, rerun_cli, how):
    """No world map under a network that lies nowhere on Earth: a built-in grid (its anchor only gives it
    lon/lat) or a net without a projection. The 3D view and the time series are there."""
    flat = net if how == "built-in grid" else dataclasses.replace(net, proj=None)
    assert flat.has_geo == (how == "built-in grid")
    path = tmp_path / "flat.rrd"
    with Recorder(flat, n_uavs=2, rrd_path=path) as rec:
        SyntheticTrial(flat, n_uavs=2, n_particles=300).run(rec, seconds=1.0)
    ents = _entities(rerun_cli, path)
    assert "/world/map/roads" in ents and "/world/uav/1/pmf" in ents
    assert not any(e.startswith("/map") for e in ents)
    out = _run(rerun_cli, "rrd", "print", "-vvv", str(path))
    assert not re.search(r"┆ \[Map\]\s+┆", out.stdout)
    assert re.search(r"┆ \[3D\]\s+┆", out.stdout) and re.search(r"┆ \[TimeSeries\]\s+┆", out.stdout)


# ----------------------------------------------------------------- observer
def test_observer_changes_nothing_and_draws_nothing(net, tmp_path):
    sim = SyntheticTrial(net, n_uavs=2, n_particles=1000)
    uav, fp, links = sim.tick(3.0)
    _, beliefs = sim.belief(3.0)
    xy, w, pmf = beliefs[0]
    copies = [a.copy() for a in (uav, fp, xy, w, pmf)]
    np_state = np.random.get_state()
    py_state = random.getstate()
    with Recorder(net, n_uavs=2, rrd_path=tmp_path / "obs.rrd") as rec:
        rec.log_map()
        rec.log_tick(3.0, target_xy=xy[0], target_heading=0.5, uav_xyz=uav, footprints=fp, links=links)
        rec.log_particles(3.0, 0, xy, w)
        rec.log_pmf(3.0, 0, pmf)
        rec.log_scalars(3.0, entropy=[1.0, 2.0], true_edge_mass=[0.1, 0.2], disagreement=0.3)
    for a, b in zip((uav, fp, xy, w, pmf), copies):
        np.testing.assert_array_equal(a, b)
    after = np.random.get_state()
    assert np_state[0] == after[0] and np.array_equal(np_state[1], after[1]) and np_state[2:] == after[2:]
    assert random.getstate() == py_state


def test_subsample_is_deterministic_and_strided():
    idx = subsample_indices(4000, 500)
    assert len(idx) == 500 and idx[0] == 0 and np.all(np.diff(idx) == 8)
    np.testing.assert_array_equal(idx, subsample_indices(4000, 500))
    np.testing.assert_array_equal(subsample_indices(300, 500), np.arange(300))
    idx = subsample_indices(1001, 500)
    assert len(np.unique(idx)) == 500 and idx.max() < 1001


def test_colour_scales():
    pmf = np.array([0.0, 1e-6, 0.01, 0.1, 0.889])
    c = pmf_colors(pmf)
    assert c.dtype == np.uint8 and c.shape == (5, 4)
    bright = c[:, :3].astype(int).sum(axis=1)
    assert bright[4] > bright[3] > bright[2]  # more mass, brighter (viridis)
    assert c[0, 3] == c[1, 3] == 40 and c[4, 3] == 255  # far below the top edge: faint
    assert (pmf_colors(np.zeros(3))[:, 3] == 40).all()
    wc = weight_colors(np.array([0.0, 0.5, 1.0]))
    assert wc.shape == (3, 3) and wc.dtype == np.uint8 and not np.array_equal(wc[0], wc[2])
    assert len({tuple(x) for x in weight_colors(np.full(10, 0.1))}) == 1


def test_pmf_length_checked(net, tmp_path):
    with Recorder(net, n_uavs=1, rrd_path=tmp_path / "x.rrd") as rec:
        with pytest.raises(ValueError, match="edges"):
            rec.log_pmf(0.0, 0, np.ones(net.n_edges + 1))


def test_size_budget(net, tmp_path):
    """≤ 2 MB per UAV per simulated minute at the caller's rates (4 UAVs, 4000 particles each)."""
    path = tmp_path / "size.rrd"
    n_uavs, seconds = 4, 30.0
    with Recorder(net, n_uavs=n_uavs, rrd_path=path) as rec:
        SyntheticTrial(net, n_uavs=n_uavs, n_particles=4000).run(rec, seconds=seconds)
    per_uav_min = path.stat().st_size / n_uavs / (seconds / 60.0)
    assert per_uav_min <= 2e6, f"{per_uav_min / 1e6:.2f} MB per UAV per simulated minute"


def test_no_uav_is_drawn_in_the_target_red():
    """The target is red; no UAV colour is within a small distance of it (UAV 3 was (214, 39, 40))."""
    from cosim.viz.colors import TARGET_RGB as _TARGET_RGB

    target = np.array(_TARGET_RGB, dtype=float)
    assert min(np.linalg.norm(uav_color(i).astype(float) - target) for i in range(20)) > 80


def _views(container, kind: str) -> list:
    """The views of type ``kind`` inside a blueprint container, depth first."""
    if type(container).__name__ == kind:
        return [container]
    inner = getattr(container, "contents", None)
    return [v for c in inner for v in _views(c, kind)] if isinstance(inner, (list, tuple)) else []


def test_viewer_layout_opens_close_with_legends_off_the_curves(net, tmp_path):
    """The 3D view opens on the search area from about one area-diagonal away (it used to open at 1.2
    net-diagonals, the city a third of the view), no time-series legend covers its curves, and their scalar
    axes open on the series' whole ranges (auto-ranged, their labels were cut as the data came in)."""
    import math

    rec = Recorder(net, n_uavs=2, rrd_path=tmp_path / "layout.rrd")
    try:
        left, right = rec.blueprint().root_container.contents
        eye = left.contents[0].properties["EyeControls3D"]
        pos = eye.position.as_arrow_array().to_pylist()[0]
        look = eye.look_target.as_arrow_array().to_pylist()[0]
        a0, b0, a1, b1 = net.area_bbox
        assert look[:2] == pytest.approx([(a0 + a1) / 2, (b0 + b1) / 2])
        dist = math.dist(pos, look)
        assert 0.7 <= dist / math.hypot(a1 - a0, b1 - b0) <= 1.0
        series = _views(right, "TimeSeriesView")
        assert len(series) == 3
        assert all(v.properties["PlotLegend"].visible.as_arrow_array().to_pylist() == [False] for v in series)
        ranges = [v.properties["ScalarAxis"].range.as_arrow_array().to_pylist()[0] for v in series]
        assert ranges == [pytest.approx([0.0, math.log(net.n_edges)], abs=0.1), [0.0, 1.0], [0.0, 2.0]]
        assert ranges[0][1] >= math.log(net.n_edges)  # entropy, nats: its top is the uniform belief's
    finally:
        rec.abort()


def test_link_colours_follow_the_radio_margin():
    from cosim.viz.recorder import margin_colors

    c = margin_colors(np.array([-5.0, 0.0, 15.0, 30.0, 80.0])).astype(int)
    assert c[0].tolist() == c[1].tolist() and c[1][0] > 200 and c[1][1] < 60  # red at (or below) the threshold
    assert c[2][0] > 200 and c[2][1] > 180  # yellow half way
    assert c[3].tolist() == c[4].tolist() and c[3][1] > c[3][0]  # green from 30 dB on


def test_a_trips_target_draws_its_route_and_destination(net, tmp_path, rerun_cli):
    """Under target.behaviour = "trips" the recording has the target's route to its destination and the
    destination itself (issue 26); under the paper's random turns it has neither. Recording changes nothing."""
    import cosim

    paths, summaries = {}, {}
    for behaviour in ("trips", "random_turns"):
        sc = cosim.load_scenario(None, [f'target.behaviour="{behaviour}"', "sim.max_time_s=20"])
        paths[behaviour] = tmp_path / f"{behaviour}.rrd"
        summaries[behaviour] = cosim.run_trial(sc, 5, 1005, rrd=str(paths[behaviour]))
        plain = cosim.run_trial(sc, 5, 1005)
        assert {k: v for k, v in plain.items() if k != "timing"} == \
               {k: v for k, v in summaries[behaviour].items() if k != "timing"}
    trips, turns = _entities(rerun_cli, paths["trips"]), _entities(rerun_cli, paths["random_turns"])
    assert {"/world/target_route", "/world/target_destination"} <= trips
    assert not {"/world/target_route", "/world/target_destination"} & turns
    assert summaries["trips"]["target"]["behaviour"] == "trips"


def _first_particle_colours(cli: str, path: Path) -> list[int]:
    """The packed RGBA colours of UAV 0's first logged particles (as ``rerun rrd print -vvv`` shows them)."""
    out = _run(cli, "rrd", "print", "-vvv", str(path))
    assert out.returncode == 0, out.stderr
    # every row of UAV 0's particle chunks, in the file's order: the first that the print shows with several
    # colours (how Rerun batches rows into chunks depends on timing, and a narrow column can cut a row to one)
    for part in out.stdout.split(" - /world/uav/0/particles - ")[1:]:
        chunk = part.split("\nChunk(", 1)[0]
        for row in re.finditer(r"^│ │ row_\S+\s+┆ \S+\s+┆ \[([0-9, ]+)", chunk, flags=re.M):
            colours = [int(x) for x in row.group(1).split(",") if x.strip()][:-1]  # (the print cuts the last short)
            if len(colours) >= 4:
                return colours
    return []


def test_destinations_particles_are_coloured_by_where_they_go(tmp_path, rerun_cli):
    """Under filter.motion = "destinations" the particles are drawn in the colour of their destination's
    bearing sector (issue 26); otherwise by weight. Recording changes nothing."""
    import cosim
    from cosim.viz.colors import HEADING_RGB as _HEADING_RGB, HEADING_SECTORS, heading_sector

    assert [HEADING_SECTORS[k] for k in heading_sector(np.radians([0, 20, 25, 90, 180, 270, 359, -90]))] == \
        ["E", "E", "NE", "N", "W", "S", "E", "S"]
    packed = {int(r) << 24 | int(g) << 16 | int(b) << 8 | 255 for r, g, b in _HEADING_RGB}
    colours = {}
    for motion in ("destinations", "random_turns"):
        sc = cosim.load_scenario(None, ['target.behaviour="trips"', f'filter.motion="{motion}"', "sim.max_time_s=5"])
        path = tmp_path / f"{motion}.rrd"
        rec = cosim.run_trial(sc, 5, 1005, rrd=str(path))
        plain = cosim.run_trial(sc, 5, 1005)
        assert {k: v for k, v in plain.items() if k != "timing"} == {k: v for k, v in rec.items() if k != "timing"}
        colours[motion] = _first_particle_colours(rerun_cli, path)
    assert len(colours["destinations"]) >= 4 and set(colours["destinations"]) <= packed
    assert len(set(colours["destinations"])) >= 3  # particles bound in several directions
    assert not set(colours["random_turns"]) <= packed
