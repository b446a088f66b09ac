"""Buildings from OpenStreetMap: footprints and heights for the urban canyon (``NAME.buildings.npz``).

A direct streaming parse of the source file (``xml.etree.ElementTree.iterparse``, gzip/bz2 as the importer
reads them), not SUMO's ``polyconvert``: polyconvert writes polygons without the height tags, and we need
``height`` / ``building:levels`` per footprint and the multipolygon relations' rings.

Kept: closed ways tagged ``building`` or ``building:part`` and ``type=multipolygon`` relations tagged
``building`` (outer rings joined from their member ways, inner rings as holes), with a vertex inside the
import's crop box. Heights: ``height`` (metres; "12", "12 m", "12.5m"), else ``building:levels`` × 3 m,
else unknown (NaN in the file; the scenario's ``network.building_height_m`` fills it when the city is
loaded, so the default is a scenario setting). Skipped and counted: fewer than three distinct points,
a self-intersecting footprint (shapely's validity), a height or level count that is not a number.

Tunnels: drivable ways tagged ``tunnel`` (any value but ``no``) or ``covered=yes``, and ways with a
negative ``layer`` that run under a building footprint; the network's edges made from them (SUMO names
an edge after its way: ``[-]WAYID#k``) are listed as ``tunnel_edges``: cameras never see them.

File (network metres, the net's projection): ``ring_ptr (R+1)``, ``ring_xy (P, 2)`` (open rings),
``poly_ptr (B+1)`` into the rings (first ring of a building is its outline, the others holes),
``height (B,)`` (NaN: unknown), ``is_part (B,)``, ``osm_id (B,)`` (relations negative), ``tunnel_edges``.
"""

from __future__ import annotations

import gzip
import bz2
import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

LEVEL_HEIGHT_M = 3.0
_NUM = re.compile(r"^\s*([0-9]+(?:[.,][0-9]+)?)\s*(m|meters|metres)?\s*$", re.IGNORECASE)


def parse_height(value: str | None) -> float | None:
    """Metres from an OSM ``height`` value, None when absent; raises ValueError when it is not a number."""
    if value is None:
        return None
    m = _NUM.match(value)
    if not m:
        raise ValueError(value)
    return float(m.group(1).replace(",", "."))


def _open(path: Path):
    name = path.name.lower()
    if name.endswith(".gz"):
        return gzip.open(path, "rb")
    if name.endswith(".bz2"):
        return bz2.open(path, "rb")
    return open(path, "rb")


def _join_rings(ways: list[list[int]]) -> list[list[int]]:
    """Join member ways end to end into closed rings (node id lists, closed: first == last)."""
    rings, pending = [], [list(w) for w in ways if len(w) >= 2]
    while pending:
        ring = pending.pop(0)
        grown = True
        while ring[0] != ring[-1] and grown:
            grown = False
            for k, w in enumerate(pending):
                if w[0] == ring[-1]:
                    ring += w[1:]
                elif w[-1] == ring[-1]:
                    ring += w[::-1][1:]
                elif w[-1] == ring[0]:
                    ring = w[:-1] + ring
                elif w[0] == ring[0]:
                    ring = w[::-1][:-1] + ring
                else:
                    continue
                pending.pop(k)
                grown = True
                break
        if ring[0] == ring[-1]:
            rings.append(ring)
    return rings


def extract_buildings(osm_path: str | os.PathLike, net, crop=None) -> tuple[dict[str, np.ndarray], dict]:
    """Buildings and tunnel edges of ``osm_path`` for ``net`` (see the module docstring).

    Returns ``(arrays, counts)``: the arrays of the buildings file and the counts for the meta.
    """
    from shapely import Polygon

    nodes: dict[int, tuple[float, float]] = {}
    ways: dict[int, tuple[list[int], dict[str, str]]] = {}
    rels: list[tuple[int, list[tuple[str, int]], dict[str, str]]] = []
    keep_tags = {"building", "building:part", "height", "building:levels", "highway", "tunnel", "covered", "layer",
                 "type"}
    with _open(Path(osm_path)) as f:
        for _, el in ET.iterparse(f, events=("end",)):
            tag = el.tag
            if tag == "node":
                nodes[int(el.get("id"))] = (float(el.get("lat")), float(el.get("lon")))
            elif tag == "way":
                refs = [int(nd.get("ref")) for nd in el.iter("nd")]
                tags = {t.get("k"): t.get("v") for t in el.iter("tag") if t.get("k") in keep_tags}
                ways[int(el.get("id"))] = (refs, tags)
            elif tag == "relation":
                tags = {t.get("k"): t.get("v") for t in el.iter("tag") if t.get("k") in keep_tags}
                if tags.get("type") == "multipolygon" and "building" in tags:
                    mem = [(m.get("role") or "", int(m.get("ref"))) for m in el.iter("member") if m.get("type") == "way"]
                    rels.append((int(el.get("id")), mem, tags))
            if tag in ("node", "way", "relation"):
                el.clear()
    counts = {"found": 0, "kept": 0, "parts": 0, "with_height": 0, "with_levels": 0, "height_unknown": 0,
              "skipped_outside": 0, "skipped_few_points": 0, "skipped_self_intersecting": 0, "skipped_bad_height": 0,
              "tunnel_ways": 0, "tunnel_edges": 0}

    def inside_crop(ids) -> bool:
        if crop is None:
            return True
        return any(crop.south <= nodes[i][0] <= crop.north and crop.west <= nodes[i][1] <= crop.east
                   for i in ids if i in nodes)

    def ring_xy(ids):
        ids = [i for i in ids if i in nodes]
        if len(ids) >= 2 and ids[0] == ids[-1]:
            ids = ids[:-1]
        lat = np.array([nodes[i][0] for i in ids])
        lon = np.array([nodes[i][1] for i in ids])
        x, y = net.lonlat_to_xy(lon, lat)
        return np.column_stack([np.asarray(x, float), np.asarray(y, float)])

    cands = []  # (osm_id, [outer, holes...] as node-id lists, tags)
    for wid, (refs, tags) in ways.items():
        if ("building" in tags or "building:part" in tags) and tags.get("building") != "no":
            cands.append((wid, [refs], tags))
    for rid, mem, tags in rels:
        outer = _join_rings([ways[r][0] for role, r in mem if role in ("outer", "") and r in ways])
        inner = _join_rings([ways[r][0] for role, r in mem if role == "inner" and r in ways])
        for k, ring in enumerate(outer):
            cands.append((-rid, [ring] + (inner if k == 0 else []), tags))
    counts["found"] = len(cands)
    ring_ptr, rings, poly_ptr, heights, parts, ids, shapes = [0], [], [0], [], [], [], []
    for oid, rs, tags in cands:
        if not inside_crop(rs[0]):
            counts["skipped_outside"] += 1
            continue
        try:
            h = parse_height(tags.get("height"))
            lv = None if h is not None or tags.get("building:levels") is None else parse_height(tags["building:levels"])
        except ValueError:
            counts["skipped_bad_height"] += 1
            continue
        xy = [ring_xy(r) for r in rs]
        if len(np.unique(np.round(xy[0], 3), axis=0)) < 3:
            counts["skipped_few_points"] += 1
            continue
        xy = [r for r in xy if len(np.unique(np.round(r, 3), axis=0)) >= 3]
        poly = Polygon(xy[0], holes=xy[1:])
        if not poly.is_valid:
            counts["skipped_self_intersecting"] += 1
            continue
        if h is not None:
            counts["with_height"] += 1
        elif lv is not None:
            counts["with_levels"] += 1
            h = lv * LEVEL_HEIGHT_M
        else:
            counts["height_unknown"] += 1
            h = math.nan
        for r in xy:
            rings.append(r)
            ring_ptr.append(ring_ptr[-1] + len(r))
        poly_ptr.append(len(rings))
        heights.append(h)
        parts.append("building:part" in tags and "building" not in tags)
        ids.append(oid)
        shapes.append(poly)
    counts["kept"] = len(heights)
    counts["parts"] = int(sum(parts))
    # tunnels: tagged, or a negative layer under a building
    from shapely import STRtree, points

    tree = STRtree(shapes) if shapes else None
    tunnel_ways = set()
    for wid, (refs, tags) in ways.items():
        if "highway" not in tags:
            continue
        tun = tags.get("tunnel", "no") != "no" or tags.get("covered") == "yes"
        if not tun and tree is not None:
            try:
                layer = int(tags.get("layer", "0"))
            except ValueError:
                layer = 0
            if layer < 0 and sum(i in nodes for i in refs) >= 1:
                tun = bool(tree.query(points(ring_xy(refs)), predicate="within").shape[1])
        if tun:
            tunnel_ways.add(wid)
    counts["tunnel_ways"] = len(tunnel_ways)
    pat = re.compile(r"^-?(\d+)")
    tunnel_edges = [e for e in net.edge_ids if (m := pat.match(e)) and int(m.group(1)) in tunnel_ways]
    counts["tunnel_edges"] = len(tunnel_edges)
    arrays = {
        "ring_ptr": np.asarray(ring_ptr, dtype=np.int64),
        "ring_xy": np.concatenate(rings) if rings else np.zeros((0, 2)),
        "poly_ptr": np.asarray(poly_ptr, dtype=np.int64),
        "height": np.asarray(heights, dtype=np.float64),
        "is_part": np.asarray(parts, dtype=bool),
        "osm_id": np.asarray(ids, dtype=np.int64),
        "tunnel_edges": np.asarray(tunnel_edges, dtype=str),
    }
    known = np.asarray(heights, dtype=float)
    known = known[np.isfinite(known)]
    counts["max_height_m"] = round(float(known.max()), 1) if known.size else None
    counts["over_50_m"] = int((known > 50).sum())
    return arrays, counts


def write_buildings(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write the buildings file atomically."""
    from cosim.common.atomic import temp_path

    path = Path(path)
    with temp_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return path
