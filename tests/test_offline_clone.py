"""A fresh clone with nothing beside it and no internet imports every city and runs every scenario (issue 37).

The repository's tracked files are copied into an empty temporary folder (what ``git clone`` gives a user:
no ``../shared`` beside it, no untracked data), and one child process runs *the copy's own code* there
(``PYTHONPATH`` = the copy, ``COSIM_OSM_PATH`` unset, a fresh ``COSIM_CACHE``, every HTTP(S) request sent to
a dead proxy on 127.0.0.1 except those to 127.0.0.1): ``cosim import-osm --recipe`` for every recipe of
``networks/`` — and ``networks/online/``'s download against a local Overpass stand-in on 127.0.0.1 — then
``cosim run`` of every scenario of ``scenarios/`` for 20 simulated seconds. Numba's compiled kernels are
copied along (a compile cache, not data), so the copy's code starts in seconds instead of compiling for a
minute. One process does all of it: one interpreter start, one kernel load.
"""

from __future__ import annotations

import gzip
import http.server
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from cosim.osm import BBox

REPO = Path(__file__).resolve().parents[1]
PAPER_BOX = BBox(32.7772, -96.8048, 32.7818, -96.7962)  # the paper's map of downtown Dallas

CHILD = r"""
import json, sys, time
from pathlib import Path
from cosim.cli import main

url, out = sys.argv[1], Path(sys.argv[2])
done = {"imports": {}, "runs": {}}
recipes = sorted(Path("networks").glob("*.toml")) + sorted(Path("networks/online").glob("*.toml"))
for r in recipes:
    extra = ["--overpass-url", url, "--timeout", "60"] if r.parent.name == "online" else []
    t0 = time.perf_counter()
    done["imports"][r.as_posix()] = [main(["import-osm", "--recipe", r.as_posix(), *extra]), time.perf_counter() - t0]
for s in sorted(Path("scenarios").glob("*.toml")):
    t0 = time.perf_counter()
    rc = main(["run", s.as_posix(), "--quiet", "--set", "sim.max_time_s=20", "--summary", str(out / f"{s.stem}.json")])
    done["runs"][s.as_posix()] = [rc, time.perf_counter() - t0]
(out / "done.json").write_text(json.dumps(done))
"""


class _Overpass:
    """A stand-in for the Overpass API on 127.0.0.1: answers every POST with ``body``, keeps the queries."""

    def __init__(self, body: bytes):
        self.queries: list[str] = []
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                import urllib.parse

                n = int(self.headers.get("Content-Length") or 0)
                outer.queries.append(urllib.parse.parse_qs(self.rfile.read(n).decode())["data"][0])
                self.send_response(200)
                self.send_header("Content-Type", "application/osm3s+xml")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/api/interpreter"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _copy_tracked(dest: Path) -> None:
    """The repository's tracked files (as ``git clone`` checks them out) and numba's cache of cosim's kernels."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    for rel in files.decode().split("\0"):
        if rel and (REPO / rel).is_file():  # a tracked file deleted in the working tree is not copied
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, dest / rel)
    for p in (REPO / "cosim").rglob("__pycache__/*.nb[ic]"):
        (dest / p.relative_to(REPO)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(p, dest / p.relative_to(REPO))


def test_a_fresh_clone_imports_every_city_and_runs_every_scenario_offline(tmp_path, lab_net):
    from cosim.engine import compile_kernels
    from cosim.world.network import load_network

    compile_kernels(lab_net)  # numba's cache holds the loop's kernels before it is copied (a load when warm)
    root = tmp_path / "fresh"
    clone, cache, out = root / "cosim", root / "cache", root / "out"
    for d in (clone, cache, out):
        d.mkdir(parents=True)
    _copy_tracked(clone)
    assert sorted(os.listdir(root)) == ["cache", "cosim", "out"]  # nothing beside the clone: no ../shared
    with gzip.open(clone / "networks" / "osm" / "dallas_downtown.osm.xml.gz") as fh:
        overpass = _Overpass(fh.read())
    env = {k: v for k, v in os.environ.items() if k not in ("COSIM_OSM_PATH", "PYTHONPATH")}
    env.update(PYTHONPATH=str(clone), COSIM_CACHE=str(cache), http_proxy="http://127.0.0.1:9",
               https_proxy="http://127.0.0.1:9", HTTP_PROXY="http://127.0.0.1:9", HTTPS_PROXY="http://127.0.0.1:9",
               no_proxy="127.0.0.1,localhost", NO_PROXY="127.0.0.1,localhost")
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD, overpass.url, str(out)], cwd=clone, env=env,
                              capture_output=True, text=True, timeout=900)
    finally:
        overpass.close()
    assert proc.returncode == 0 and (out / "done.json").exists(), proc.stderr[-3000:]
    done = json.loads((out / "done.json").read_text())
    print("seconds:", {k: round(v[1], 2) for k, v in {**done["imports"], **done["runs"]}.items()})

    recipes = sorted(p.relative_to(REPO).as_posix() for p in [*REPO.glob("networks/*.toml"),
                                                               *REPO.glob("networks/online/*.toml")])
    scenarios = sorted(p.relative_to(REPO).as_posix() for p in REPO.glob("scenarios/*.toml"))
    assert sorted(done["imports"]) == recipes and len(recipes) >= 8
    assert sorted(done["runs"]) == scenarios and len(scenarios) >= 6
    failed = {k: v for k, v in {**done["imports"], **done["runs"]}.items() if v[0] != 0}
    assert not failed, f"{failed}\n{proc.stderr[-3000:]}"

    # every city came from the clone's own networks/osm/ (or the local Overpass) and is a usable, geo-referenced net
    for r in recipes:
        meta = json.loads(next((cache / "networks").glob(f"{Path(r).stem}.meta.json")).read_text())
        src = meta["source"]
        if src == "netgenerate --grid":
            continue
        if r.startswith("networks/online/"):
            assert src["kind"] == "overpass" and src["url"] == overpass.url
        else:
            assert src["kind"] == "file" and Path(src["path"]).parent == clone / "networks" / "osm", (r, src)
        net = load_network(cache / "networks" / f"{meta['name']}.net.xml")
        assert net.has_geo and net.dropped_edges == 0 and meta["counts"]["edges"] == net.n_edges
        i = np.linspace(0, len(net.shape_xy) - 1, 20).astype(int)
        lon, lat = net.xy_to_lonlat(net.shape_xy[i, 0], net.shape_xy[i, 1])
        x2, y2 = net.lonlat_to_xy(lon, lat)
        assert np.max(np.hypot(x2 - net.shape_xy[i, 0], y2 - net.shape_xy[i, 1])) < 0.01
    # the download asked for the paper's box grown by the recipe's 150 m margin
    (query,) = overpass.queries
    grown = PAPER_BOX.grown(150.0)
    assert f"[bbox:{grown.overpass()}]" in query
    # downtown Dallas offline: the paper's box is the search area, its one-way loops closed through the margin
    dallas = json.loads((cache / "networks" / "dallas_downtown.meta.json").read_text())
    area = dallas["search_area"]
    assert area["bbox"] == [32.7772, -96.8048, 32.7818, -96.7962] and area["margin_m"] == 150
    assert 790 < area["size_m"][0] < 820 and 500 < area["size_m"][1] < 525  # 804 x 512 m
    assert area["edges_inside"] >= 100 and area["length_inside_m"] > 10_000
    assert dallas["counts"]["traffic_lights"] == 0
    signals = json.loads((cache / "networks" / "dallas_downtown_signals.meta.json").read_text())
    assert signals["counts"]["traffic_lights"] >= 50 and signals["guess_tls"]
    # every scenario ran a trial on the network it names
    for s in scenarios:
        summary = json.loads((out / f"{Path(s).stem}.json").read_text())
        assert summary["status"] in ("captured", "censored") and 0 < summary["sim_time_s"] <= 20.0 + 1e-9, s
