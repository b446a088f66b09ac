"""Import OpenStreetMap data into a clean, drivable SUMO network (``cosim import-osm``).

Pipeline (see ``docs/import.md`` for the reasons behind each choice):

1. **Read** an OSM XML file (plain, gzip or bzip2, detected by its first bytes) or **download** a
   bounding box from an Overpass API endpoint (timeout, size cap, partial download deleted).
2. **Prepare** it in Python with a streaming parser (``xml.etree.ElementTree.iterparse``): keep the
   ``highway=*`` ways, the nodes they use and the turn-restriction relations; optionally **crop** to a
   bounding box (a node is kept when it lies inside; a way is cut into its runs of consecutive kept
   nodes, runs of one node are dropped); without ``--keep-tls`` remove the traffic-signal tags.
   Malformed input (truncated XML, non-OSM XML, no drivable road) is a :class:`UserError` here,
   before netconvert runs.
3. **Convert** with SUMO's ``netconvert`` (argument list, never a shell string): passenger edges
   only, geometry nodes removed, junction clusters joined, isolated edges removed, U-turns only at
   dead ends, SUMO's OSM typemap.
4. **Keep the largest strongly connected component** of the edge successor graph (the same
   definition as :func:`cosim.network.load_network`): netconvert can only keep weakly connected
   components, so we compute the component in Python and run netconvert again on its own output
   with ``--keep-edges.input-file`` until nothing is dropped.
5. **Write** ``NAME.net.xml`` (renamed into place from a work folder beside it) and then
   ``NAME.meta.json`` (source, bbox, options, counts, edge length stats, SUMO version).

Bounding boxes are ``south,west,north,east`` in degrees everywhere.
"""

from __future__ import annotations

import bz2
import contextlib
import gzip
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
import zlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterator
from xml.sax.saxutils import quoteattr

from cosim import __version__
from cosim.common.atomic import prepare_parent, write_text
from cosim.world.cache import BUILTIN_GRIDS, build_grid, network_path, sumo_binary
from cosim.common.errors import UserError

DEFAULT_OVERPASS_URL = "https://overpass-api.de/api/interpreter"
MAX_BBOX_DEG2 = 0.25  # largest accepted bbox area, square degrees (about 50 x 55 km at 30 deg N)
DEFAULT_TYPEMAPS = ("osmNetconvert.typ.xml",)
ATTRIBUTION = "Data © OpenStreetMap contributors, ODbL"
_CHUNK = 64 * 1024
_SYNTHETIC_WAY_ID = 10**15  # ids of the extra pieces of a way that leaves and re-enters the crop box

#: netconvert options for every OSM import (inputs, outputs, typemaps, TLS and --lefthand are added).
BASE_OPTIONS: tuple[str, ...] = (
    "--geometry.remove",  # nodes that only shape a road become geometry points
    "--roundabouts.guess",  # right of way inside roundabouts
    "--ramps.guess",  # acceleration lanes on motorway ramps (no-op in a grid)
    "--junctions.join",  # one junction per real crossing (OSM draws dual carriageways as 2-4 nodes)
    "--remove-edges.isolated",  # edges that connect to nothing
    "--keep-edges.by-vclass", "passenger",  # drivable roads only
    "--no-turnarounds.except-deadend",  # U-turns only where the road ends (incl. at a crop border)
    "--output.street-names",  # names for maps and logs
)
#: Traffic lights. Default: none at all (the paper's target never waits at a red light).
TLS_DISCARD: tuple[str, ...] = ("--tls.discard-loaded",)
#: With --keep-tls: SUMO's recommended OSM signal handling.
TLS_KEEP: tuple[str, ...] = ("--tls.guess-signals", "--tls.discard-simple", "--tls.join")


# --------------------------------------------------------------------------- bounding boxes
@dataclass(frozen=True)
class BBox:
    """A geographic bounding box, degrees."""

    south: float
    west: float
    north: float
    east: float

    def contains(self, lat: float, lon: float) -> bool:
        return self.south <= lat <= self.north and self.west <= lon <= self.east

    @property
    def area_deg2(self) -> float:
        return (self.north - self.south) * (self.east - self.west)

    def size_m(self) -> tuple[float, float]:
        """(east-west, north-south) extent in metres (spherical approximation)."""
        lat = math.radians((self.south + self.north) / 2)
        k = 6371008.8 * math.pi / 180
        return (self.east - self.west) * k * math.cos(lat), (self.north - self.south) * k

    def as_list(self) -> list[float]:
        return [self.south, self.west, self.north, self.east]

    def overpass(self) -> str:
        return f"{self.south:.7f},{self.west:.7f},{self.north:.7f},{self.east:.7f}"


def parse_bbox(value, *, key: str = "--bbox", file: str | None = None) -> BBox:
    """Parse and check ``south,west,north,east`` (a string or a sequence of 4 numbers)."""
    if isinstance(value, str):
        parts = [p for p in re.split(r"[,\s]+", value.strip()) if p]
    elif isinstance(value, (list, tuple)):
        parts = list(value)
    else:
        raise UserError(f"expected south,west,north,east in degrees, got {value!r}", file=file, key=key)
    if len(parts) != 4:
        raise UserError(f"expected 4 numbers south,west,north,east in degrees, got {value!r}", file=file, key=key)
    try:
        s, w, n, e = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise UserError(f"expected 4 numbers south,west,north,east in degrees, got {value!r}",
                        file=file, key=key) from None
    if not all(math.isfinite(v) for v in (s, w, n, e)):
        raise UserError("bbox values must be finite numbers", file=file, key=key)
    if not (-90 <= s <= 90 and -90 <= n <= 90):
        raise UserError(f"latitudes must lie in [-90, 90] (got south={s:g}, north={n:g})", file=file, key=key)
    if not (-180 <= w <= 180 and -180 <= e <= 180):
        raise UserError(f"longitudes must lie in [-180, 180] (got west={w:g}, east={e:g})", file=file, key=key)
    if s >= n:
        raise UserError(f"south ({s:g}) must be less than north ({n:g}); the order is south,west,north,east",
                        file=file, key=key)
    if w >= e:
        raise UserError(f"west ({w:g}) must be less than east ({e:g}); the order is south,west,north,east "
                        "(boxes across the 180th meridian are not supported)", file=file, key=key)
    box = BBox(s, w, n, e)
    if box.area_deg2 > MAX_BBOX_DEG2:
        raise UserError(f"bbox too large: {box.area_deg2:.3g} square degrees (at most {MAX_BBOX_DEG2}); "
                        "import a city, not a region", file=file, key=key)
    return box


# --------------------------------------------------------------------------- typemaps
def typemap_path(name: str) -> Path:
    """A typemap by file name from SUMO's ``data/typemap`` folder, or a path to one."""
    p = Path(name)
    if p.is_file():
        return p
    import sumo

    q = Path(sumo.SUMO_HOME) / "data" / "typemap" / name
    if not q.is_file():
        raise UserError(f"typemap {name!r} not found (looked in {q.parent})", key="options.typemaps")
    return q


def drivable_highways(typemaps: tuple[str, ...] | list[str] = DEFAULT_TYPEMAPS) -> frozenset[str]:
    """The ``highway=*`` values that the typemaps open to passenger cars (later typemaps override)."""
    types: dict[str, bool] = {}
    for name in typemaps:
        root = ET.parse(typemap_path(name)).getroot()
        for t in root.iter("type"):
            tid = t.get("id", "")
            if not tid.startswith("highway.") or "|" in tid:
                continue
            allow = (t.get("allow") or "").split()
            disallow = (t.get("disallow") or "").split()
            if t.get("discard") == "true":
                ok = False
            elif t.get("allow") is not None:
                ok = "passenger" in allow or "all" in allow
            else:
                ok = "passenger" not in disallow and "all" not in disallow
            types[tid.split(".", 1)[1]] = ok
    return frozenset(k for k, ok in types.items() if ok)


# --------------------------------------------------------------------------- reading OSM XML
@contextlib.contextmanager
def _open_osm(path: Path) -> Iterator[IO[bytes]]:
    """Open plain, gzip or bzip2 OSM XML by its magic bytes (the extension is not trusted)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(3)
    except OSError as exc:
        raise UserError(f"cannot read the OSM file ({exc.strerror})", file=str(path)) from None
    if head[:2] == b"\x1f\x8b":
        opener = gzip.open
    elif head == b"BZh":
        opener = bz2.open
    else:
        opener = open
    with opener(path, "rb") as fh:
        yield fh


def _iter_osm(path: Path) -> Iterator[ET.Element]:
    """Stream the top-level elements (node, way, relation, bounds, remark) of an OSM file.

    Each element is complete when yielded and cleared afterwards. Raises :class:`UserError` for
    broken compression, malformed/truncated XML and a root element other than ``<osm>``.
    """
    try:
        with _open_osm(path) as fh:
            ctx = ET.iterparse(fh, events=("start", "end"))
            depth = 0
            root = None
            for event, elem in ctx:
                if event == "start":
                    if depth == 0:
                        root = elem
                        if elem.tag != "osm":
                            raise UserError(f"not OpenStreetMap XML (root element <{elem.tag}>, expected <osm>)",
                                            file=str(path))
                    depth += 1
                    continue
                depth -= 1
                if depth == 1:
                    yield elem
                    elem.clear()
                    if root is not None:
                        root.clear()
            if root is None:
                raise UserError("empty file, not OpenStreetMap XML", file=str(path))
    except ET.ParseError as exc:
        raise UserError(f"malformed or truncated XML ({exc})", file=str(path)) from None
    except (EOFError, OSError, zlib.error) as exc:
        raise UserError(f"corrupt or truncated compressed file ({exc})", file=str(path)) from None


@dataclass
class Prepared:
    """What :func:`prepare_osm` kept."""

    nodes: int = 0
    ways: int = 0  # highway ways written (after cutting at the crop border)
    drivable_ways: int = 0
    relations: int = 0
    signals_removed: int = 0
    input_bounds: list[float] | None = None


def _is_signal_tag(k: str, v: str) -> bool:
    return (k in ("highway", "crossing") and "traffic_signal" in v) or k == "traffic_signals"


def prepare_osm(src: Path, dest: Path, *, crop: BBox | None = None, keep_tls: bool = False,
                drivable: frozenset[str] | None = None) -> Prepared:
    """Filter (and crop) ``src`` into a plain OSM XML file ``dest`` for netconvert.

    Two streaming passes over ``src``: the first collects the ``highway`` ways and restriction
    relations, the second the nodes those ways use (inside ``crop`` when given). The output lists
    nodes, ways and relations in input order, so it depends only on the input (deterministic).
    """
    drivable = drivable_highways() if drivable is None else drivable
    ways: list[tuple[int, list[int], list[tuple[str, str]]]] = []
    rels: list[ET.Element] = []
    used: set[int] = set()
    info = Prepared()
    n_drivable_in = 0
    for el in _iter_osm(src):
        tag = el.tag
        if tag == "way":
            tags = [(t.get("k", ""), t.get("v", "")) for t in el.iter("tag")]
            hw = next((v for k, v in tags if k == "highway"), None)
            if hw is None:
                continue
            try:
                refs = [int(nd.get("ref")) for nd in el.iter("nd")]
                wid = int(el.get("id"))
            except (TypeError, ValueError):
                raise UserError(f"way {el.get('id')!r} has a missing or non-integer id/ref", file=str(src)) from None
            ways.append((wid, refs, tags))
            used.update(refs)
            n_drivable_in += hw in drivable
        elif tag == "relation":
            if any(t.get("k") == "type" and (t.get("v") or "").startswith("restriction") for t in el.iter("tag")):
                rel = ET.Element("relation", {"id": el.get("id", "")})
                for child in el:
                    if child.tag in ("member", "tag"):
                        ET.SubElement(rel, child.tag, dict(child.attrib))
                rels.append(rel)
        elif tag == "bounds":
            with contextlib.suppress(TypeError, ValueError):
                info.input_bounds = [float(el.get(a)) for a in ("minlat", "minlon", "maxlat", "maxlon")]
        elif tag == "remark":
            text = (el.text or "").strip()
            if "error" in text.lower():
                raise UserError(f"the OSM data reports an error: {text[:200]}", file=str(src))
    if n_drivable_in == 0:
        raise UserError("no drivable roads in this OSM file (no way tagged highway="
                        f"{'|'.join(sorted(drivable)[:6])}|...)", file=str(src))

    nodes: dict[int, tuple[str, str, list[tuple[str, str]]]] = {}
    order: list[int] = []
    for el in _iter_osm(src):
        if el.tag != "node":
            continue
        try:
            nid = int(el.get("id"))
        except (TypeError, ValueError):
            raise UserError(f"node {el.get('id')!r} has a missing or non-integer id", file=str(src)) from None
        if nid not in used or nid in nodes:
            continue
        lat_s, lon_s = el.get("lat"), el.get("lon")
        try:
            lat, lon = float(lat_s), float(lon_s)
        except (TypeError, ValueError):
            raise UserError(f"node {nid} has no valid lat/lon", file=str(src)) from None
        if crop is not None and not crop.contains(lat, lon):
            continue
        tags = []
        for t in el.iter("tag"):
            k, v = t.get("k", ""), t.get("v", "")
            if not keep_tls and _is_signal_tag(k, v):
                info.signals_removed += 1
                continue
            tags.append((k, v))
        nodes[nid] = (lat_s, lon_s, tags)
        order.append(nid)

    out_ways: list[tuple[int, list[int], list[tuple[str, str]]]] = []
    for wid, refs, tags in ways:
        runs: list[list[int]] = []
        cur: list[int] = []
        for r in refs:
            if r in nodes:
                cur.append(r)
            else:
                if len(cur) >= 2:
                    runs.append(cur)
                cur = []
        if len(cur) >= 2:
            runs.append(cur)
        for k, run in enumerate(runs):
            out_ways.append((wid if k == 0 else _SYNTHETIC_WAY_ID + 100 * wid + k, run, tags))
    kept_nodes = {r for _, run, _ in out_ways for r in run}
    kept_ways = {wid for wid, _, _ in out_ways}
    info.ways = len(out_ways)
    info.drivable_ways = sum(1 for _, _, tags in out_ways if dict(tags).get("highway") in drivable)
    if info.drivable_ways == 0:
        raise UserError("no drivable roads inside the crop bbox "
                        f"{','.join(f'{v:g}' for v in crop.as_list())}" if crop else
                        "no drivable roads with their nodes in this OSM file", file=str(src))

    with open(dest, "w", encoding="utf-8") as out:
        out.write('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="cosim.osm">\n')
        b = crop.as_list() if crop else info.input_bounds
        if b:
            out.write(f'  <bounds minlat="{b[0]!r}" minlon="{b[1]!r}" maxlat="{b[2]!r}" maxlon="{b[3]!r}"/>\n')
        for nid in order:
            if nid not in kept_nodes:
                continue
            lat_s, lon_s, tags = nodes[nid]
            if tags:
                out.write(f'  <node id="{nid}" lat={quoteattr(lat_s)} lon={quoteattr(lon_s)}>\n')
                for k, v in tags:
                    out.write(f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>\n")
                out.write("  </node>\n")
            else:
                out.write(f'  <node id="{nid}" lat={quoteattr(lat_s)} lon={quoteattr(lon_s)}/>\n')
            info.nodes += 1
        for wid, run, tags in out_ways:
            out.write(f'  <way id="{wid}">\n')
            for r in run:
                out.write(f'    <nd ref="{r}"/>\n')
            for k, v in tags:
                out.write(f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>\n")
            out.write("  </way>\n")
        for rel in rels:
            members = [m for m in rel if m.tag == "member"]
            ok = all((m.get("type") == "way" and _int_or_none(m.get("ref")) in kept_ways)
                     or (m.get("type") == "node" and _int_or_none(m.get("ref")) in kept_nodes) for m in members)
            if not ok or not members:
                continue
            out.write(f"  <relation id={quoteattr(rel.get('id', ''))}>\n")
            for child in rel:
                attrs = " ".join(f"{k}={quoteattr(v)}" for k, v in child.attrib.items())
                out.write(f"    <{child.tag} {attrs}/>\n")
            out.write("  </relation>\n")
            info.relations += 1
        out.write("</osm>\n")
    return info


def _int_or_none(v):
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


# --------------------------------------------------------------------------- Overpass download
def overpass_query(bbox: BBox, drivable: frozenset[str] | None = None, *, server_timeout_s: int = 180,
                   max_bytes: int | None = None) -> str:
    """Overpass QL for the drivable highways in ``bbox``, their nodes and turn restrictions.

    The usual ``out body; >; out skel qt;`` recipe, except that the nodes are printed with ``body``
    rather than ``skel``: ``skel`` drops node tags, and netconvert needs ``highway=traffic_signals``
    for ``--keep-tls``.
    """
    drivable = drivable_highways() if drivable is None else drivable
    values = "|".join(sorted(drivable))
    settings = f"[out:xml][timeout:{int(server_timeout_s)}]"
    if max_bytes:
        settings += f"[maxsize:{int(max(max_bytes, 1 << 20))}]"
    return (f"{settings}[bbox:{bbox.overpass()}];\n"
            f'way["highway"~"^({values})$"]->.roads;\n'
            "(.roads; rel(bw.roads)[\"type\"~\"^restriction\"];);\n"
            "out body;\n>;\nout body qt;\n")


def download_overpass(bbox: BBox, dest: Path, *, url: str = DEFAULT_OVERPASS_URL, timeout_s: float = 120.0,
                      max_bytes: int = 64 << 20, drivable: frozenset[str] | None = None) -> int:
    """POST the query for ``bbox`` to ``url`` and stream the answer into ``dest``; returns bytes read.

    ``timeout_s`` bounds every socket operation and the whole transfer; more than ``max_bytes``
    stops the transfer. Every failure (unreachable host, HTTP error, HTML instead of XML, too large,
    too slow) is a :class:`UserError` and ``dest`` is deleted.
    """
    key = "--overpass-url"
    if not re.match(r"^https?://", url or ""):
        raise UserError(f"not an http(s) URL: {url!r}", key=key)
    query = overpass_query(bbox, drivable, server_timeout_s=max(1, int(timeout_s)), max_bytes=max_bytes)
    body = urllib.parse.urlencode({"data": query}).encode()
    req = urllib.request.Request(url, data=body, method="POST", headers={
        "User-Agent": f"cosim/{__version__} (OSM import)",
        "Content-Type": "application/x-www-form-urlencoded"})
    deadline = time.monotonic() + timeout_s
    mb = max_bytes / 1e6
    total = 0
    try:
        try:
            with urllib.request.urlopen(req, timeout=timeout_s) as resp, open(dest, "wb") as out:
                ctype = resp.headers.get("Content-Type", "")
                length = resp.headers.get("Content-Length")
                if length and length.isdigit() and int(length) > max_bytes:
                    raise UserError(f"Overpass answer too large ({int(length) / 1e6:.1f} MB > --max-mb {mb:g}); "
                                    "use a smaller bbox or raise --max-mb", key=key)
                first = b""
                while True:
                    if time.monotonic() > deadline:
                        raise TimeoutError
                    chunk = resp.read(_CHUNK)
                    if not chunk:
                        break
                    total += len(chunk)
                    if total > max_bytes:
                        raise UserError(f"Overpass answer exceeds --max-mb {mb:g} MB; use a smaller bbox "
                                        "or raise --max-mb", key=key)
                    if len(first) < 512:
                        first += chunk[:512]
                    out.write(chunk)
                head = first.lstrip()[:200].lower()
                if "html" in ctype.lower() or head.startswith((b"<!doctype html", b"<html")):
                    raise UserError(f"{url} answered with an HTML page, not OSM XML "
                                    f"({_html_title(first) or 'is it an Overpass API endpoint?'})", key=key)
                if total == 0:
                    raise UserError(f"{url} answered with an empty body", key=key)
        except urllib.error.HTTPError as exc:
            detail = ""
            with contextlib.suppress(Exception):
                detail = _html_title(exc.read(4096)) or ""
            raise UserError(f"Overpass request failed: HTTP {exc.code} {exc.reason} from {url}"
                            + (f" ({detail})" if detail else "")
                            + ("; the server is busy, retry later" if exc.code in (429, 502, 503, 504) else ""),
                            key=key) from None
        except (TimeoutError, OSError) as exc:  # socket.timeout is TimeoutError; URLError is an OSError
            reason = getattr(exc, "reason", exc)
            if isinstance(exc, TimeoutError) or isinstance(reason, TimeoutError) or "timed out" in str(reason):
                raise UserError(f"Overpass download timed out after {timeout_s:g} s ({url}); "
                                "retry, raise --timeout or use a smaller bbox", key=key) from None
            raise UserError(f"cannot reach the Overpass API at {url} ({reason}); offline? "
                            "import a local file instead: cosim import-osm --osm FILE --crop S,W,N,E",
                            key=key) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            dest.unlink()
        raise
    return total


def _html_title(data: bytes) -> str | None:
    m = re.search(rb"<title>(.*?)</title>", data or b"", re.I | re.S)
    if m:
        return m.group(1).decode("utf-8", "replace").strip()[:120]
    m = re.search(rb"<h1>(.*?)</h1>", data or b"", re.I | re.S)
    return m.group(1).decode("utf-8", "replace").strip()[:120] if m else None


# --------------------------------------------------------------------------- netconvert
def _run_netconvert(args: list[str], log: Path, *, timeout_s: float = 1800.0, what: str = "") -> float:
    """Run netconvert with an argument list; returns its wall time in seconds.

    A non-zero exit is a :class:`UserError` carrying netconvert's error lines.
    """
    t0 = time.perf_counter()
    with open(log, "wb") as fh:
        try:
            proc = subprocess.run(args, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise UserError(f"netconvert took longer than {timeout_s:g} s{' on ' + what if what else ''}") from None
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        text = log.read_text(encoding="utf-8", errors="replace")
        errors = [ln.strip() for ln in text.splitlines() if ln.startswith("Error")] or text.strip().splitlines()[-2:]
        msg = " | ".join(errors)[:400] or f"exit code {proc.returncode}"
        raise UserError(f"netconvert failed{' on ' + what if what else ''}: {msg}")
    return dt


def sumo_version() -> str:
    try:
        out = subprocess.run([sumo_binary("netconvert"), "--version"], capture_output=True, text=True, timeout=60)
        m = re.search(r"netconvert\s+(v?[\w.+-]+)", out.stdout)
        return m.group(1) if m else out.stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def netconvert_options(*, keep_tls: bool = False, lefthand: bool = False,
                       extra: tuple[str, ...] | list[str] = ()) -> list[str]:
    """The netconvert options of an OSM import, without input/output/typemap file names."""
    opts = list(BASE_OPTIONS) + list(TLS_KEEP if keep_tls else TLS_DISCARD)
    if lefthand:
        opts.append("--lefthand")
    opts += list(extra)
    return opts


def _net_counts(path: Path) -> tuple[int, int, list[str]]:
    """(non-internal edges, non-internal junctions, ids of traffic-light junctions) of a .net.xml."""
    edges = junctions = 0
    tls: list[str] = []
    for _, el in ET.iterparse(path, events=("end",)):
        if el.tag == "edge":
            if el.get("function") != "internal":
                edges += 1
            el.clear()
        elif el.tag == "junction":
            if el.get("type") != "internal":
                junctions += 1
            if el.get("type") in ("traffic_light", "traffic_light_unregulated", "traffic_light_right_on_red"):
                tls.append(el.get("id"))
            el.clear()
    return edges, junctions, tls


def strip_header(text: str) -> str:
    """A .net.xml without netconvert's leading comment (it carries a date and the input paths)."""
    return re.sub(r"<!--.*?-->", "", text, count=1, flags=re.S)


# --------------------------------------------------------------------------- the import
@dataclass
class ImportResult:
    name: str
    net_path: Path
    meta_path: Path
    meta: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One paragraph for the CLI: name, path, counts, size, time."""
        m = self.meta
        c = m.get("counts", {})
        ln = m.get("edge_length_m", {})
        ext = m.get("extent_m") or [0.0, 0.0]
        dropped = m.get("scc", {}).get("dropped_edges", 0)
        tls = "kept" if m.get("keep_tls") else "discarded"
        text = (f"Imported network {self.name!r} into {self.net_path}: {c.get('edges')} edges, "
                f"{c.get('junctions')} junctions, {ln.get('total', 0) / 1000:.1f} km of road "
                f"(median edge {ln.get('median', 0):.0f} m), {ext[0]:.0f} x {ext[1]:.0f} m; "
                f"{dropped} edges outside the largest strongly connected part removed; "
                f"{c.get('traffic_lights', 0)} traffic lights ({tls}); "
                f"{m.get('import_time_s', 0):.1f} s with SUMO {m.get('sumo_version')}.")
        if m.get("attribution"):
            text += f" {m['attribution']}."
        return text


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _meta_path(net: Path) -> Path:
    return net.with_name(net.name[: -len(".net.xml")] + ".meta.json")


def _output_path(name: str, out_dir: str | os.PathLike | None) -> Path:
    default = network_path(name)  # validates the name
    if out_dir is None:
        return default
    d = Path(out_dir).expanduser()
    if d.exists() and not d.is_dir():
        raise UserError("is a file, expected an output folder", file=str(d), key="--out")
    return d / default.name


def import_osm(osm: str | os.PathLike | None = None, *, name: str, bbox: BBox | None = None,
               crop: BBox | None = None, out_dir: str | os.PathLike | None = None, lefthand: bool = False,
               keep_tls: bool = False, overpass_url: str | None = None, timeout_s: float = 120.0,
               max_mb: float = 64.0, typemaps: tuple[str, ...] | list[str] = DEFAULT_TYPEMAPS,
               extra_options: tuple[str, ...] | list[str] = (), recipe: str | None = None) -> ImportResult:
    """Import a local OSM file (``osm``, optionally cropped to ``crop``) or download ``bbox``.

    Writes ``NAME.net.xml`` and ``NAME.meta.json`` into ``out_dir`` (default: the cache's networks
    folder). Nothing is left in ``out_dir`` but these two files, whatever fails.
    """
    t0 = time.perf_counter()
    if (osm is None) == (bbox is None):
        raise UserError("give exactly one source: an OSM file or a bbox to download", key="--osm/--bbox")
    if max_mb <= 0:
        raise UserError(f"must be positive, got {max_mb:g}", key="--max-mb")
    if timeout_s <= 0:
        raise UserError(f"must be positive, got {timeout_s:g}", key="--timeout")
    net_path = _output_path(name, out_dir)
    src_path = None
    if osm is not None:
        src_path = Path(osm).expanduser()
        if not src_path.is_file():
            raise UserError("OSM file not found", file=str(src_path), key="--osm")
    elif crop is None:
        crop = bbox
    typemaps = tuple(typemaps)
    type_files = [str(typemap_path(t)) for t in typemaps]
    drivable = drivable_highways(typemaps)
    options = netconvert_options(keep_tls=keep_tls, lefthand=lefthand, extra=extra_options)
    nc = sumo_binary("netconvert")
    prepare_parent(net_path, key="--out")
    work = Path(tempfile.mkdtemp(prefix=f".{name}.import-", dir=net_path.parent))
    runs: list[float] = []  # netconvert wall times
    try:
        if src_path is None:
            src_path = work / "download.osm.xml"
            url = overpass_url or DEFAULT_OVERPASS_URL
            nbytes = download_overpass(bbox, src_path, url=url, timeout_s=timeout_s, max_bytes=int(max_mb * 1e6),
                                       drivable=drivable)
            source = {"kind": "overpass", "url": url, "bbox": bbox.as_list(), "bytes": nbytes,
                      "query": overpass_query(bbox, drivable, server_timeout_s=max(1, int(timeout_s)),
                                              max_bytes=int(max_mb * 1e6)),
                      "downloaded_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        else:
            source = {"kind": "file", "path": str(src_path.resolve()), "bytes": src_path.stat().st_size}
        source["sha256"] = _sha256(src_path)
        prepared_osm = work / "input.osm.xml"
        prep = prepare_osm(src_path, prepared_osm, crop=crop, keep_tls=keep_tls, drivable=drivable)

        current = work / "pass1.net.xml"
        runs.append(_run_netconvert([nc, "--osm-files", str(prepared_osm), "--type-files", ",".join(type_files),
                                     "--output-file", str(current), *options], work / "pass1.log",
                                    what=str(src_path if source["kind"] == "file" else "the download")))
        # keep the largest strongly connected part; repeat: removing edges can split the rest
        from cosim.world.network import load_network

        dropped_total = 0
        passes = 1
        for _ in range(5):
            n_edges, n_junctions, tls = _net_counts(current) if current.exists() else (0, 0, [])
            if n_edges == 0:
                raise UserError("no drivable roads survived netconvert (passenger edges only)", file=str(src_path))
            try:
                net = load_network(current)
            except UserError as exc:
                raise UserError(f"imported network is unusable: {exc.message}", file=str(src_path)) from None
            extra_tls = tls if not keep_tls else []
            if n_edges == net.n_edges and not extra_tls:
                break
            dropped_total += n_edges - net.n_edges
            keep_file = work / f"keep{passes}.txt"
            keep_file.write_text("\n".join(sorted(net.edge_ids)) + "\n", encoding="utf-8")
            nxt = work / f"pass{passes + 1}.net.xml"
            args = [nc, "--sumo-net-file", str(current), "--keep-edges.input-file", str(keep_file),
                    "--output-file", str(nxt), "--geometry.remove", "--no-turnarounds.except-deadend",
                    "--output.street-names"]
            if lefthand:
                args.append("--lefthand")
            if extra_tls:
                args += ["--tls.unset", ",".join(sorted(extra_tls))]
            runs.append(_run_netconvert(args, work / f"pass{passes + 1}.log", what="the strongly connected part"))
            current = nxt
            passes += 1
        else:
            raise UserError("the largest strongly connected part did not settle after 5 netconvert passes",
                            file=str(src_path))

        import numpy as np

        lengths = net.length
        x0, y0, x1, y1 = net.bbox
        meta = {
            "name": name,
            "recipe": recipe,
            "source": source,
            "crop_bbox": crop.as_list() if crop else None,
            "crop_size_m": [round(v, 1) for v in crop.size_m()] if crop else None,
            "keep_tls": keep_tls,
            "lefthand": lefthand,
            "typemaps": list(typemaps),
            "netconvert_options": options,
            "prepared": {"nodes": prep.nodes, "ways": prep.ways, "drivable_ways": prep.drivable_ways,
                         "restriction_relations": prep.relations, "signal_tags_removed": prep.signals_removed},
            "counts": {"edges": n_edges, "junctions": n_junctions, "traffic_lights": len(tls)},
            "scc": {"dropped_edges": dropped_total, "netconvert_passes": passes},
            "edge_length_m": {"min": round(float(lengths.min()), 2), "median": round(float(np.median(lengths)), 2),
                              "mean": round(float(lengths.mean()), 2), "max": round(float(lengths.max()), 2),
                              "total": round(float(lengths.sum()), 1)},
            "extent_m": [round(x1 - x0, 1), round(y1 - y0, 1)],
            "proj": net.proj,
            "sumo_version": sumo_version(),
            "cosim_version": __version__,
            "netconvert_time_s": round(sum(runs), 3),
            "attribution": ATTRIBUTION,
        }
        meta["import_time_s"] = round(time.perf_counter() - t0, 3)
        # meta first: a reader that sees the net also sees its meta
        meta_path = write_text(_meta_path(net_path), json.dumps(meta, indent=2) + "\n")
        os.replace(current, net_path)  # same folder: an atomic rename
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return ImportResult(name, net_path, meta_path, meta)


# --------------------------------------------------------------------------- recipes
def repo_root() -> Path | None:
    """The repository root (the folder holding pyproject.toml), if cosim runs from a checkout."""
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() else None


def osm_search_path() -> list[Path]:
    """Folders searched for a recipe's OSM file: ``COSIM_OSM_PATH`` or ``../shared/osm`` then ``.``.

    Relative entries are resolved against the repository root and against the current folder.
    """
    env = os.environ.get("COSIM_OSM_PATH")
    entries = [e for e in env.split(os.pathsep) if e] if env else ["../shared/osm", "."]
    bases = [b for b in (repo_root(), Path.cwd()) if b is not None]
    out: list[Path] = []
    for e in entries:
        p = Path(e).expanduser()
        cands = [p] if p.is_absolute() else [b / p for b in bases]
        for c in cands:
            c = Path(os.path.normpath(c))
            if c not in out:
                out.append(c)
    return out


def find_osm_file(filename: str, *, recipe: str | None = None) -> Path:
    p = Path(filename).expanduser()
    if p.is_absolute():
        if p.is_file():
            return p
        raise UserError(f"OSM file {filename} not found", file=recipe, key="source.file")
    folders = osm_search_path()
    for d in folders:
        if (d / p).is_file():
            return d / p
    raise UserError(f"OSM file {filename!r} not found in {os.pathsep.join(map(str, folders))} "
                    "(set COSIM_OSM_PATH)", file=recipe, key="source.file")


@dataclass
class Recipe:
    """A network recipe (``networks/NAME.toml``)."""

    path: Path
    name: str
    kind: str = "osm"  # "osm" or "grid"
    description: str = ""
    file: str | None = None  # source.file
    bbox: BBox | None = None  # source.bbox (download)
    overpass_url: str | None = None
    crop: BBox | None = None
    grid: str | None = None
    lefthand: bool = False
    keep_tls: bool = False
    typemaps: tuple[str, ...] = DEFAULT_TYPEMAPS
    netconvert_args: tuple[str, ...] = ()


_RECIPE_KEYS = {"name", "kind", "description", "attribution", "source", "crop", "grid", "options"}
_SOURCE_KEYS = {"file", "bbox", "overpass_url"}
_OPTION_KEYS = {"lefthand", "keep_tls", "typemaps", "netconvert_args"}


def load_recipe(path: str | os.PathLike) -> Recipe:
    """Read and check a recipe TOML file."""
    from cosim.config.scenario import read_toml

    p = Path(path).expanduser()
    if not p.is_file() and not p.is_absolute() and repo_root() is not None and (repo_root() / p).is_file():
        p = repo_root() / p
    f = str(p)
    data, _ = read_toml(p, what="recipe file", key="--recipe")

    def check_keys(table, allowed, prefix):
        if not isinstance(table, dict):
            raise UserError("expected a table", file=f, key=prefix.rstrip("."))
        for k in table:
            if k not in allowed:
                raise UserError(f"unknown key (allowed: {', '.join(sorted(allowed))})", file=f, key=prefix + k)

    check_keys(data, _RECIPE_KEYS, "")
    src = data.get("source", {})
    opts = data.get("options", {})
    check_keys(src, _SOURCE_KEYS, "source.")
    check_keys(opts, _OPTION_KEYS, "options.")
    name = data.get("name", p.name.removesuffix(".toml"))
    if not isinstance(name, str):
        raise UserError("expected a string", file=f, key="name")
    kind = data.get("kind", "osm")
    if kind not in ("osm", "grid"):
        raise UserError(f"expected 'osm' or 'grid', got {kind!r}", file=f, key="kind")
    r = Recipe(path=p, name=name, kind=kind, description=str(data.get("description", "")))
    for k in ("lefthand", "keep_tls"):
        if k in opts:
            if not isinstance(opts[k], bool):
                raise UserError("expected true or false", file=f, key=f"options.{k}")
            setattr(r, k, opts[k])
    for k in ("typemaps", "netconvert_args"):
        if k in opts:
            v = opts[k]
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise UserError("expected a list of strings", file=f, key=f"options.{k}")
            setattr(r, k, tuple(v))
    if kind == "grid":
        grid = data.get("grid", name)
        if grid not in BUILTIN_GRIDS:
            raise UserError(f"unknown built-in grid {grid!r} (known: {', '.join(BUILTIN_GRIDS)})", file=f, key="grid")
        r.grid = grid
        return r
    if ("file" in src) == ("bbox" in src):
        raise UserError("give exactly one of source.file (a local OSM file) or source.bbox (download)",
                        file=f, key="source")
    if "file" in src:
        if not isinstance(src["file"], str):
            raise UserError("expected a file name", file=f, key="source.file")
        r.file = src["file"]
    else:
        r.bbox = parse_bbox(src["bbox"], key="source.bbox", file=f)
    if "overpass_url" in src:
        r.overpass_url = str(src["overpass_url"])
    if "crop" in data:
        r.crop = parse_bbox(data["crop"], key="crop", file=f)
    return r


def import_recipe(path: str | os.PathLike, *, name: str | None = None, out_dir: str | os.PathLike | None = None,
                  crop: BBox | None = None, lefthand: bool = False, keep_tls: bool = False,
                  overpass_url: str | None = None, timeout_s: float = 120.0, max_mb: float = 64.0) -> ImportResult:
    """Build the network a recipe describes. Keyword arguments override (or add to) the recipe."""
    r = load_recipe(path)
    name = name or r.name
    if r.kind == "grid":
        t0 = time.perf_counter()
        out = _output_path(name, out_dir)
        build_grid(BUILTIN_GRIDS[r.grid], out)
        import numpy as np

        from cosim.world.network import load_network

        net = load_network(out)
        n_edges, n_junctions, _ = _net_counts(out)
        meta_path = _meta_path(out)
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        x0, y0, x1, y1 = net.bbox
        meta.update({"name": name, "recipe": str(r.path), "counts": {"edges": n_edges, "junctions": n_junctions,
                                                                      "traffic_lights": 0},
                     "edge_length_m": {"min": round(float(net.length.min()), 2), "median": round(float(np.median(net.length)), 2),
                                       "mean": round(float(net.length.mean()), 2),
                                       "max": round(float(net.length.max()), 2),
                                       "total": round(float(net.length.sum()), 1)},
                     "extent_m": [round(x1 - x0, 1), round(y1 - y0, 1)], "sumo_version": sumo_version(),
                     "import_time_s": round(time.perf_counter() - t0, 3)})
        write_text(meta_path, json.dumps(meta, indent=2) + "\n")
        return ImportResult(name, out, meta_path, meta)
    common = dict(name=name, out_dir=out_dir, lefthand=lefthand or r.lefthand, keep_tls=keep_tls or r.keep_tls,
                  timeout_s=timeout_s, max_mb=max_mb, typemaps=r.typemaps, extra_options=r.netconvert_args,
                  recipe=str(r.path))
    if r.file is not None:
        return import_osm(find_osm_file(r.file, recipe=str(r.path)), crop=crop or r.crop, **common)
    return import_osm(bbox=r.bbox, crop=crop or r.crop, overpass_url=overpass_url or r.overpass_url, **common)


# --------------------------------------------------------------------------- CLI
def _default_name(args) -> str:
    if args.osm:
        base = Path(args.osm).name
        for suf in (".gz", ".bz2", ".xml", ".osm"):
            base = base.removesuffix(suf)
        base = re.sub(r"[^A-Za-z0-9_-]+", "_", base).strip("_")
        return base or "osm"
    return "bbox_" + re.sub(r"[^0-9]+", "_", args.bbox).strip("_")


def main_import(args) -> int:
    """``cosim import-osm``: import, then print one paragraph (name, path, counts, time)."""
    crop = parse_bbox(args.crop_bbox, key="--crop") if getattr(args, "crop_bbox", None) else None
    if args.name is not None:
        try:
            network_path(args.name)
        except UserError as exc:
            raise UserError(exc.message, key="--name") from None
    common = dict(out_dir=args.out, lefthand=args.lefthand, keep_tls=args.keep_tls, timeout_s=args.timeout,
                  max_mb=args.max_mb)
    if args.recipe:
        res = import_recipe(args.recipe, name=args.name, crop=crop, overpass_url=args.overpass_url, **common)
    elif args.osm:
        res = import_osm(args.osm, name=args.name or _default_name(args), crop=crop, **common)
    else:
        if crop is not None:
            raise UserError("--crop goes with --osm or --recipe; --bbox already crops to its box", key="--crop")
        bbox = parse_bbox(args.bbox, key="--bbox")
        res = import_osm(bbox=bbox, name=args.name or _default_name(args), overpass_url=args.overpass_url, **common)
    print(res.summary())
    return 0


__all__ = [
    "ATTRIBUTION", "BBox", "DEFAULT_OVERPASS_URL", "ImportResult", "Recipe", "download_overpass",
    "drivable_highways", "find_osm_file", "import_osm", "import_recipe", "load_recipe", "main_import",
    "netconvert_options", "osm_search_path", "overpass_query", "parse_bbox", "prepare_osm",
    "strip_header",
]
