"""OSM import: real netconvert, real files, local HTTP servers on 127.0.0.1 (no mocks).

The real extracts are the sample cities that ship in ``networks/osm/``; nothing here skips for want of a
city. Nothing derived from OSM data is written outside the per-test temporary folders.
"""

from __future__ import annotations

import gzip
import hashlib
import http.server
import json
import os
import re
import threading
from pathlib import Path

import numpy as np
import pytest

from cosim import cli
from cosim.world.cache import BUILTIN_GRIDS, resolve_network
from cosim.common.errors import UserError
from cosim.world.network import load_network
from cosim.osm import (BBox, download_overpass, find_osm_file, import_osm, import_recipe, load_recipe,
                       osm_search_path, parse_bbox, prepare_osm, sample_osm_dir, strip_header)

REPO = Path(__file__).resolve().parents[1]
RECIPES = REPO / "networks"
SAMPLES = RECIPES / "osm"
#: the sample extracts no recipe imports (every other one is imported by its recipes in test_offline_clone.py)
WHOLE_ONLY = ["osnabrueck_martini.osm.xml.gz", "west_oakland.osm.xml.gz"]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """A fresh cache per test, so that a stale network can never hide a broken import."""
    monkeypatch.setenv("COSIM_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


# --------------------------------------------------------------------------- a handwritten city
# 3 x 3 grid of junctions 11..33 (~111 m blocks); row 2 and column 2 are one-way; a two-way dead end
# (way 301), a one-way dead end (302, a sink), a disconnected two-way street (401), a footway (501)
# and a traffic signal at junction 22.
def _node(nid, lat, lon, tags=()):
    t = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags)
    return f'<node id="{nid}" lat="{lat:.7f}" lon="{lon:.7f}">{t}</node>' if t else \
        f'<node id="{nid}" lat="{lat:.7f}" lon="{lon:.7f}"/>'


def _way(wid, refs, **tags):
    nds = "".join(f'<nd ref="{r}"/>' for r in refs)
    tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
    return f'<way id="{wid}">{nds}{tg}</way>'


def fixture_osm() -> str:
    nodes = [_node(10 * r + c, 10 + 0.001 * (r - 1), 10 + 0.001 * (c - 1),
                   [("highway", "traffic_signals")] if (r, c) == (2, 2) else ()) for r in (1, 2, 3) for c in (1, 2, 3)]
    nodes += [_node(41, 10.003, 10.002), _node(42, 10.003, 10.000),
              _node(51, 10.000, 10.010), _node(52, 10.001, 10.010), _node(53, 10.002, 10.010),
              _node(61, 9.999, 10.000)]
    ways = [_way(101, [11, 12, 13], highway="residential", name="First"),
            _way(102, [21, 22, 23], highway="residential", oneway="yes"),
            _way(103, [31, 32, 33], highway="residential"),
            _way(201, [11, 21, 31], highway="residential"),
            _way(202, [12, 22, 32], highway="residential", oneway="yes"),
            _way(203, [13, 23, 33], highway="residential"),
            _way(301, [33, 41], highway="residential"),
            _way(302, [31, 42], highway="residential", oneway="yes"),
            _way(401, [51, 52, 53], highway="residential"),
            _way(501, [11, 61], highway="footway")]
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="hand">\n'
            '<bounds minlat="9.998" minlon="9.999" maxlat="10.004" maxlon="10.011"/>\n'
            + "\n".join(nodes + ways) + "\n</osm>\n")


FIXTURE_BBOX = "9.998,9.999,10.004,10.011"


@pytest.fixture
def city(tmp_path) -> Path:
    p = tmp_path / "hand.osm"
    p.write_text(fixture_osm(), encoding="utf-8")
    return p


def _way_edges(ids, way: int) -> list[str]:
    return [e for e in ids if re.fullmatch(rf"-?{way}(#\d+)?", e)]


def _check_net(res):
    net = load_network(res.net_path)
    meta = json.loads(res.meta_path.read_text(encoding="utf-8"))
    assert net.n_edges > 0
    assert (net.out_degree > 0).all(), "every edge must have a successor"
    assert net.dropped_edges == 0, "the import keeps only the largest strongly connected part"
    assert meta["counts"]["edges"] == net.n_edges
    assert meta["counts"]["junctions"] == net.n_nodes
    assert meta["edge_length_m"]["total"] == pytest.approx(net.total_length, abs=0.1)
    assert meta["sumo_version"].startswith("1.")
    return net, meta


# --------------------------------------------------------------------------- imports
def test_fixture_city(city, _cache):
    res = import_osm(city, name="hand")
    assert res.net_path == _cache / "networks" / "hand.net.xml"
    net, meta = _check_net(res)
    ids = net.edge_ids
    assert _way_edges(ids, 301) and len(_way_edges(ids, 301)) == 2, "two-way dead end kept (U-turn at its end)"
    assert not _way_edges(ids, 302), "one-way dead end (a sink) removed"
    assert not _way_edges(ids, 401), "disconnected street removed"
    assert not _way_edges(ids, 501), "footway is not drivable"
    assert not [e for e in ids if e.startswith("-102") or e.startswith("-202")], "one-way streets stay one-way"
    assert _way_edges(ids, 102) and _way_edges(ids, 202)
    assert meta["counts"]["traffic_lights"] == 0 and "traffic_light" not in res.net_path.read_text()
    assert meta["source"]["kind"] == "file" and meta["crop_bbox"] is None
    assert sorted(p.name for p in res.net_path.parent.iterdir()) == ["hand.buildings.npz", "hand.meta.json", "hand.net.xml"]
    assert resolve_network("hand") == res.net_path


def test_fixture_keep_tls_and_lefthand(city, tmp_path):
    res = import_osm(city, name="hand", keep_tls=True, lefthand=True, out_dir=tmp_path / "out")
    _, meta = _check_net(res)
    text = res.net_path.read_text()
    assert meta["counts"]["traffic_lights"] >= 1 and "<tlLogic" in text
    assert re.search(r'<net [^>]*lefthand="true"', text)


def test_guessed_traffic_lights(city, tmp_path, capsys):
    """--guess-tls: netconvert's --tls.guess lights junctions by lanes x speed of their incoming roads (the hand
    city: one-lane 50 km/h streets, 27.8 m/s at a crossing of two), reported in the summary and the meta;
    OSM's signal (junction 22) is dropped unless --keep-tls, and the lights survive the strongly connected pass."""
    def run(*extra):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        assert cli.main(["import-osm", "--osm", str(city), "--name", "hand", "--out", str(out), *extra]) == 0
        line = capsys.readouterr().out
        return json.loads((out / "hand.meta.json").read_text()), line, (out / "hand.net.xml").read_text()

    meta, line, _ = run()
    assert meta["counts"]["traffic_lights"] == 0 and "0 traffic lights (discarded)" in line
    assert not meta["guess_tls"] and meta["tls_guess_threshold_mps"] is None
    meta, line, _ = run("--guess-tls")  # netconvert's default 69.44 m/s: no junction of the hand city is that big
    assert meta["counts"]["traffic_lights"] == 0 and meta["tls_guess_threshold_mps"] == pytest.approx(69.444, abs=1e-3)
    assert "0 traffic lights (guessed by netconvert's --tls.guess, threshold 69.4 m/s; OSM's discarded)" in line
    meta, line, text = run("--guess-tls", "--tls-threshold", "20")
    n = meta["counts"]["traffic_lights"]
    assert n >= 3 and f"{n} traffic lights (guessed by netconvert's --tls.guess, threshold 20.0 m/s;" in line
    assert text.count("<tlLogic ") == n and "--tls.guess" in meta["netconvert_options"]
    assert meta["prepared"]["signal_tags_removed"] == 1
    meta, line, _ = run("--guess-tls", "--tls-threshold", "20", "--keep-tls")
    assert meta["counts"]["traffic_lights"] >= n and "(OSM's kept, the others guessed" in line
    assert meta["prepared"]["signal_tags_removed"] == 0
    assert cli.main(["import-osm", "--osm", str(city), "--tls-threshold", "20"]) == 2
    assert capsys.readouterr().err.strip() == "cosim: error: --tls-threshold: goes with --guess-tls"
    assert cli.main(["import-osm", "--recipe", str(RECIPES / "lab_grid.toml"), "--guess-tls"]) == 2
    assert "not a built-in grid" in capsys.readouterr().err


def test_guessed_lights_stop_a_trips_target_at_red(dallas_signals):
    """Downtown Dallas offline has no signal tags; networks/dallas_downtown_signals.toml guesses lights at its
    crossings (74), and a ``trips`` target then waits at red ones like a car: asked through libsumo, the light
    ahead of the standing car is red (or amber), and it drives through green ones."""
    import libsumo

    from cosim.world.traffic import TARGET_ID, Traffic

    meta = dallas_signals.meta
    assert meta["guess_tls"] and meta["counts"]["traffic_lights"] >= 50 and meta["counts"]["junctions"] <= 100
    net = load_network(dallas_signals.net_path)
    dt = 0.5
    red_s, green_s, stops = 0.0, 0.0, 0
    tr = Traffic(net, dt)
    try:
        tr.lookahead_s = dt
        tr.start(seed=5, rng=np.random.default_rng(5), max_speed_mps=13.9, behaviour="trips", max_time_s=900)
        standing = False
        for _ in range(int(900 / dt)):
            p = tr.step()
            ahead = libsumo.vehicle.getNextTLS(TARGET_ID)
            near = ahead[0] if ahead and ahead[0][2] < 12.0 else None
            now = p.speed < 0.1 and near is not None
            if now:
                assert near[3] in "rRyYu", f"standing {near[2]:.1f} m before light {near[0]} at state {near[3]!r}"
                red_s += dt
                stops += not standing
            elif near is not None and near[3] in "gG" and p.speed > 3.0:
                green_s += dt
            standing = now
        assert tr.trip_counters()["trips_done"] >= 2
    finally:
        tr.close()
    assert stops >= 3 and red_s >= 30.0, (stops, red_s)
    assert green_s > 0, "and it drives through the green ones"


def test_crop_cuts_ways_at_the_border(tmp_path):
    # way 1 runs inside -> outside -> inside: two pieces; way 2 has one node inside: dropped
    nodes = [_node(1, 10.0, 10.0), _node(2, 10.0, 10.001), _node(3, 10.0, 10.005), _node(4, 10.0, 10.002),
             _node(5, 10.0, 10.0025), _node(6, 10.001, 10.0), _node(7, 10.001, 10.009)]
    ways = [_way(1, [1, 2, 3, 4, 5], highway="residential"), _way(2, [6, 7], highway="residential")]
    src = tmp_path / "c.osm"
    src.write_text('<osm version="0.6">' + "".join(nodes + ways) + "</osm>", encoding="utf-8")
    info = prepare_osm(src, tmp_path / "out.osm", crop=BBox(9.999, 9.999, 10.0005, 10.003))
    text = (tmp_path / "out.osm").read_text()
    assert info.ways == 2 and text.count("<way ") == 2
    assert '<way id="1">' in text and 'ref="3"' not in text and 'id="7"' not in text
    again = tmp_path / "again.osm"
    prepare_osm(src, again, crop=BBox(9.999, 9.999, 10.0005, 10.003))
    assert again.read_text() == text, "cropping is deterministic"


def test_every_sample_city_is_listed_checked_and_used():
    """networks/osm/ holds what its README and SHA256SUMS list, byte for byte, and every file is either a
    recipe's source or imported whole below (so each one is imported by some test)."""
    files = sorted(p.name for p in SAMPLES.glob("*.osm*"))
    assert sample_osm_dir() == SAMPLES and len(files) >= 5
    sums = dict(reversed(line.split()) for line in (SAMPLES / "SHA256SUMS").read_text().splitlines())
    assert sorted(sums) == files
    for name in files:
        assert hashlib.sha256((SAMPLES / name).read_bytes()).hexdigest() == sums[name], name
    readme = (SAMPLES / "README.md").read_text()
    assert "© OpenStreetMap contributors, ODbL 1.0" in readme and all(f"`{n}`" in readme for n in files)
    used = {load_recipe(r).file for r in RECIPES.glob("*.toml")} - {None}
    assert set(files) == used | set(WHOLE_ONLY), "a sample city that nothing imports"


@pytest.mark.parametrize("name", WHOLE_ONLY, ids=lambda n: n.split(".")[0])
def test_sample_extracts_no_recipe_uses(name, tmp_path):
    src = SAMPLES / name
    res = import_osm(src, name=src.name.split(".")[0], out_dir=tmp_path / "out")
    net, meta = _check_net(res)
    assert net.has_geo and meta["proj"].startswith("+proj=utm")
    assert meta["counts"]["traffic_lights"] == 0
    assert meta["source"]["sha256"] and meta["netconvert_options"]
    assert net.n_edges >= 20
    # lon/lat round trip on a real city, < 1 cm
    i = np.linspace(0, len(net.shape_xy) - 1, 50).astype(int)
    x, y = net.shape_xy[i, 0], net.shape_xy[i, 1]
    lon, lat = net.xy_to_lonlat(x, y)
    x2, y2 = net.lonlat_to_xy(lon, lat)
    assert np.max(np.hypot(x2 - x, y2 - y)) < 0.01
    # and the geo-reference is right: the junctions lie within the extract's lat/lon extent (+ ~1 km)
    b = net.bbox
    lo_lon, lo_lat = net.xy_to_lonlat(b[0], b[1])
    with gzip.open(src, "rt", encoding="utf-8") as fh:
        head = fh.read(4000)
    m = re.search(r'<bounds minlat="([-\d.]+)" minlon="([-\d.]+)"', head)
    if m:
        assert abs(float(lo_lat) - float(m.group(1))) < 0.01 and abs(float(lo_lon) - float(m.group(2))) < 0.02


def test_recipe_aguascalientes_centro_crop(aguascalientes_centro):
    res = aguascalientes_centro  # imported once per session (conftest)
    net, meta = _check_net(res)
    w, h = meta["crop_size_m"]
    assert 760 < w < 850 and 470 < h < 530, "the crop box is the paper's ~800 x 500 m"
    ew, eh = meta["extent_m"]
    assert ew <= w + 30 and eh <= h + 30, "nothing outside the crop box"
    assert ew > 0.6 * w and eh > 0.6 * h
    assert meta["recipe"].endswith("aguascalientes_centro.toml")
    assert meta["source"]["path"] == str(SAMPLES / "aguascalientes_centro.osm.xml.gz"), "found beside the recipe"


def test_recipe_lab_grid_anchor():
    res = import_recipe(RECIPES / "lab_grid.toml")
    net = load_network(res.net_path)
    assert net.n_nodes == 25 and (net.out_degree > 0).all()
    k = int(np.argmin(np.hypot(net.node_xy[:, 0], net.node_xy[:, 1])))
    assert np.allclose(net.node_xy[k], (0.0, 0.0))
    lon, lat = net.xy_to_lonlat(*net.node_xy[k])
    assert (float(lon), float(lat)) == pytest.approx(BUILTIN_GRIDS["lab_grid"].anchor_lonlat, abs=1e-9)
    assert json.loads(res.meta_path.read_text())["counts"]["edges"] == net.n_edges


def test_recipes_parse():
    names = {p.stem for p in RECIPES.glob("*.toml")}
    assert {"dallas_downtown", "dallas_downtown_signals", "aguascalientes_centro", "aguascalientes_full",
            "lab_grid"} <= names
    paper_box = BBox(32.7772, -96.8048, 32.7818, -96.7962)  # the paper's map of downtown Dallas
    dallas = load_recipe(RECIPES / "dallas_downtown.toml")
    assert dallas.crop == paper_box and dallas.file == "dallas_downtown.osm.xml.gz" and dallas.bbox is None
    assert dallas.margin_m == 150 and not dallas.guess_tls
    w, h = dallas.crop.size_m()
    assert 760 < w < 850 and 470 < h < 540
    online = load_recipe(RECIPES / "online" / "dallas_downtown_online.toml")
    assert online.bbox == paper_box and online.file is None and online.margin_m == 150
    signals = load_recipe(RECIPES / "dallas_downtown_signals.toml")
    assert signals.crop == paper_box and signals.guess_tls and signals.tls_guess_threshold_mps == 27.7
    assert load_recipe(RECIPES / "aguascalientes_full.toml").crop is None


def test_reimport_is_identical(city, tmp_path):
    a = import_osm(city, name="hand", out_dir=tmp_path / "a").net_path.read_text()
    b = import_osm(city, name="hand", out_dir=tmp_path / "b").net_path.read_text()
    assert strip_header(a) == strip_header(b)
    assert "<net " in strip_header(a)


# --------------------------------------------------------------------------- the bbox download
class _Server:
    """A local HTTP server in a thread; ``mode`` picks the answer."""

    def __init__(self, mode: str, body: bytes = b""):
        self.release = threading.Event()
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *a):  # quiet
                pass

            def do_POST(self):
                n = int(self.headers.get("Content-Length") or 0)
                outer.request = self.rfile.read(n)
                if mode == "ok":
                    self.send_response(200)
                    self.send_header("Content-Type", "application/osm3s+xml")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                elif mode == "error500":
                    page = b"<html><head><title>500 Internal Server Error</title></head><body>oops</body></html>"
                    self.send_response(500)
                    self.send_header("Content-Type", "text/html")
                    self.end_headers()
                    self.wfile.write(page)
                elif mode == "html200":
                    self.send_response(200)
                    self.send_header("Content-Type", "text/html; charset=utf-8")
                    self.end_headers()
                    self.wfile.write(b"<!DOCTYPE html><html><head><title>Login required</title></head></html>")
                elif mode == "big":  # no Content-Length: the client must count while reading
                    self.send_response(200)
                    self.send_header("Content-Type", "application/osm3s+xml")
                    self.end_headers()
                    try:
                        for _ in range(100):
                            self.wfile.write(body)
                    except OSError:  # the client hung up at its cap, as it should
                        pass
                elif mode == "hang":
                    outer.release.wait(15)

        class Server(http.server.ThreadingHTTPServer):
            daemon_threads = True

            def handle_error(self, request, client_address):  # a client hanging up is not news
                pass

        self.httpd = Server(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/api/interpreter"

    def close(self):
        self.release.set()
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    made = []

    def make(mode, body=b""):
        s = _Server(mode, body)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def test_bbox_download(server, tmp_path, capsys):
    srv = server("ok", fixture_osm().encode())
    out = tmp_path / "out"
    rc = cli.main(["import-osm", "--bbox", FIXTURE_BBOX, "--name", "dl", "--out", str(out),
                   "--overpass-url", srv.url, "--timeout", "10"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "dl" in captured.out and "edges" in captured.out and "junctions" in captured.out
    assert "OpenStreetMap contributors" in captured.out
    assert sorted(p.name for p in out.iterdir()) == ["dl.buildings.npz", "dl.meta.json", "dl.net.xml"]
    meta = json.loads((out / "dl.meta.json").read_text())
    assert meta["source"]["kind"] == "overpass" and meta["source"]["url"] == srv.url
    assert meta["crop_bbox"] == parse_bbox(FIXTURE_BBOX).as_list()
    q = srv.request.decode()
    assert q.startswith("data=") and "out+body" in q and "highway" in q
    net = load_network(out / "dl.net.xml")
    assert not _way_edges(net.edge_ids, 401) and _way_edges(net.edge_ids, 301)


@pytest.mark.parametrize("mode,args,needle", [
    ("error500", [], "HTTP 500"),
    ("html200", [], "HTML page"),
    ("big", ["--max-mb", "0.01"], "--max-mb"),
    ("hang", ["--timeout", "1"], "timed out"),
])
def test_bbox_download_failures(server, tmp_path, capsys, mode, args, needle):
    srv = server(mode, fixture_osm().encode())
    out = tmp_path / "out"
    rc = cli.main(["import-osm", "--bbox", FIXTURE_BBOX, "--name", "dl", "--out", str(out),
                   "--overpass-url", srv.url, "--timeout", "10", *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("cosim: error:") and "\n" not in err and needle in err
    assert not out.exists() or list(out.iterdir()) == [], "no half-written files"


def test_download_offline_and_partial_file_deleted(tmp_path):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    dest = tmp_path / "x.osm"
    with pytest.raises(UserError, match="cannot reach"):
        download_overpass(parse_bbox(FIXTURE_BBOX), dest, url=f"http://127.0.0.1:{port}/", timeout_s=2)
    assert not dest.exists()


def test_online_dallas_recipe_unreachable_is_one_line(tmp_path, capsys):
    rc = cli.main(["import-osm", "--recipe", str(RECIPES / "online" / "dallas_downtown_online.toml"),
                   "--overpass-url", "http://127.0.0.1:9/api/interpreter", "--timeout", "2", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "Overpass" in err
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- malformed input
def _run_bad(capsys, argv):
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("cosim: error:") and "\n" not in err
    return err


def test_truncated_xml(tmp_path, capsys):
    p = tmp_path / "trunc.osm"
    text = fixture_osm()
    p.write_text(text[: len(text) // 2], encoding="utf-8")
    err = _run_bad(capsys, ["import-osm", "--osm", str(p), "--out", str(tmp_path / "out")])
    assert "trunc.osm" in err and "XML" in err
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_truncated_gzip(tmp_path, capsys):
    p = tmp_path / "trunc.osm.gz"
    data = gzip.compress(fixture_osm().encode())
    p.write_bytes(data[: len(data) // 2])
    err = _run_bad(capsys, ["import-osm", "--osm", str(p), "--out", str(tmp_path / "out")])
    assert "trunc.osm.gz" in err


def test_no_drivable_roads(tmp_path, capsys):
    p = tmp_path / "paths.osm.xml"
    p.write_text('<osm version="0.6">' + _node(1, 10, 10) + _node(2, 10.001, 10)
                 + _way(1, [1, 2], highway="footway") + "</osm>", encoding="utf-8")
    err = _run_bad(capsys, ["import-osm", "--osm", str(p), "--out", str(tmp_path / "out")])
    assert "paths.osm.xml" in err and "no drivable roads" in err


def test_non_osm_xml(tmp_path, capsys):
    p = tmp_path / "track.gpx"
    p.write_text('<?xml version="1.0"?><gpx><trk/></gpx>', encoding="utf-8")
    err = _run_bad(capsys, ["import-osm", "--osm", str(p)])
    assert "track.gpx" in err and "not OpenStreetMap" in err


def test_bad_bboxes(city, capsys):
    err = _run_bad(capsys, ["import-osm", "--bbox", "10.1,10,10.0,10.1", "--overpass-url", "http://127.0.0.1:9/"])
    assert "--bbox" in err and "south" in err
    err = _run_bad(capsys, ["import-osm", "--osm", str(city), "--crop", "10.1,10,10.0,10.1"])
    assert "--crop" in err and "south" in err
    err = _run_bad(capsys, ["import-osm", "--bbox", "30,-100,31,-99", "--overpass-url", "http://127.0.0.1:9/"])
    assert "too large" in err
    err = _run_bad(capsys, ["import-osm", "--bbox", "30,-100,31", "--overpass-url", "http://127.0.0.1:9/"])
    assert "south,west,north,east" in err
    err = _run_bad(capsys, ["import-osm", "--osm", str(city), "--crop", "20,20,20.01,20.01"])
    assert "no drivable roads inside the crop" in err


def test_missing_files(tmp_path, capsys):
    err = _run_bad(capsys, ["import-osm", "--osm", str(tmp_path / "nope.osm")])
    assert "nope.osm" in err
    r = tmp_path / "r.toml"
    r.write_text('name = "r"\n[source]\nfile = "does_not_exist.osm.gz"\n', encoding="utf-8")
    err = _run_bad(capsys, ["import-osm", "--recipe", str(r)])
    assert "does_not_exist.osm.gz" in err and "COSIM_OSM_PATH" in err
    r.write_text('name = "r"\nbogus = 1\n[source]\nfile = "x.osm"\n', encoding="utf-8")
    err = _run_bad(capsys, ["import-osm", "--recipe", str(r)])
    assert "bogus" in err


def test_osm_path_env(city, tmp_path, monkeypatch):
    monkeypatch.setenv("COSIM_OSM_PATH", str(city.parent))
    r = tmp_path / "mine.toml"
    r.write_text(f'name = "mine"\n[source]\nfile = "{city.name}"\n', encoding="utf-8")
    res = import_recipe(r)
    assert json.loads(res.meta_path.read_text())["source"]["path"] == str(city.resolve())


def test_recipes_find_their_city_beside_themselves_from_any_folder(tmp_path, monkeypatch):
    """With COSIM_OSM_PATH unset, from another folder, a recipe's file is found in networks/osm/ beside it; the
    default search path holds nothing but the repository root and the current folder (no ../shared/osm)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("COSIM_OSM_PATH", raising=False)
    for recipe in ("dallas_downtown", "aguascalientes_centro", "monaco"):
        r = load_recipe(RECIPES / f"{recipe}.toml")
        assert find_osm_file(r.file, recipe=str(r.path)) == SAMPLES / r.file
    assert osm_search_path() == [REPO, tmp_path.resolve()]
    assert osm_search_path(RECIPES / "monaco.toml")[:2] == [RECIPES, SAMPLES]
    # a file beside the recipe wins over the sample of the same name; COSIM_OSM_PATH comes after both
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "r.toml").write_text('name = "r"\n[source]\nfile = "west_oakland.osm.xml.gz"\n', encoding="utf-8")
    monkeypatch.setenv("COSIM_OSM_PATH", str(SAMPLES))
    assert find_osm_file("west_oakland.osm.xml.gz", recipe=str(mine / "r.toml")) == SAMPLES / "west_oakland.osm.xml.gz"
    (mine / "west_oakland.osm.xml.gz").write_bytes((SAMPLES / "west_oakland.osm.xml.gz").read_bytes())
    assert find_osm_file("west_oakland.osm.xml.gz", recipe=str(mine / "r.toml")) == mine / "west_oakland.osm.xml.gz"


def test_corrupt_file_of_a_recipe_names_the_file_and_the_recipe_key(tmp_path, capsys):
    """A recipe whose file is truncated or is no OSM: exit 2, one line naming the recipe, source.file and the
    file; nothing written."""
    data = (SAMPLES / "west_oakland.osm.xml.gz").read_bytes()
    (tmp_path / "cut.osm.xml.gz").write_bytes(data[: len(data) // 2])
    (tmp_path / "track.osm").write_text('<?xml version="1.0"?><gpx><trk/></gpx>', encoding="utf-8")
    for name in ("cut.osm.xml.gz", "track.osm"):
        r = tmp_path / f"r_{name.split('.')[0]}.toml"
        r.write_text(f'name = "r"\n[source]\nfile = "{name}"\n', encoding="utf-8")
        err = _run_bad(capsys, ["import-osm", "--recipe", str(r), "--out", str(tmp_path / "out")])
        assert err.startswith(f"cosim: error: {r}: source.file: {tmp_path / name}: "), err
        assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_margin_needs_a_box_and_a_sane_value(capsys, tmp_path):
    """--margin makes the crop box the search area: without a box, or negative, it is one clear line."""
    src = tmp_path / "x.osm.xml"
    src.write_text('<osm version="0.6"></osm>')
    assert cli.main(["import-osm", "--osm", str(src), "--name", "m", "--out", str(tmp_path), "--margin", "50"]) == 2
    assert "--margin" in capsys.readouterr().err
    assert cli.main(["import-osm", "--osm", str(src), "--name", "m", "--out", str(tmp_path), "--margin", "-5",
                     "--crop", "21.87,-102.28,21.874,-102.272"]) == 2
    assert "--margin" in capsys.readouterr().err
    assert not any(tmp_path.glob("m.*"))
