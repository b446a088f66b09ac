"""Step 2 of the OSM import: read the OSM XML and keep what netconvert needs.

The file is opened as plain, gzip or bzip2 XML, told apart by its first bytes (the extension is
not trusted), and read with a streaming parser (``xml.etree.ElementTree.iterparse``): keep the
``highway=*`` ways, the nodes they use and the turn-restriction relations; optionally **crop** to a
bounding box (a node is kept when it lies inside; a way is cut into its runs of consecutive kept
nodes, runs of one node are dropped); without ``--keep-tls`` remove the traffic-signal tags.
Malformed input (truncated XML, non-OSM XML, no drivable road) is a :class:`UserError` here,
before netconvert runs. Which ``highway`` values are drivable comes from SUMO's typemaps
(:func:`drivable_highways`). The bounding box (:class:`BBox`, :func:`parse_bbox`) lives here, the lowest module
of the import: :mod:`cosim.osm.source` downloads a box and imports it from here, and this module imports nothing
of the others (no circle).
"""

from __future__ import annotations

import bz2
import contextlib
import gzip
import math
import re
import zlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterator
from xml.sax.saxutils import quoteattr

from cosim.common.errors import UserError

DEFAULT_TYPEMAPS = ("osmNetconvert.typ.xml",)
MAX_BBOX_DEG2 = 0.25  # largest accepted bbox area, square degrees (about 50 x 55 km at 30 deg N)
_SYNTHETIC_WAY_ID = 10**15  # ids of the extra pieces of a way that leaves and re-enters the crop box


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

    def grown(self, margin_m: float) -> "BBox":
        """This box with ``margin_m`` metres added on every side (spherical approximation)."""
        k = 6371008.8 * math.pi / 180
        dlat = margin_m / k
        dlon = margin_m / (k * math.cos(math.radians((self.south + self.north) / 2)))
        return BBox(self.south - dlat, self.west - dlon, self.north + dlat, self.east + dlon)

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


__all__ = ["BBox", "DEFAULT_TYPEMAPS", "MAX_BBOX_DEG2", "Prepared", "drivable_highways", "parse_bbox", "prepare_osm",
           "typemap_path"]
