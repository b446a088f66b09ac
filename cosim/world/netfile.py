"""Reading a SUMO ``.net.xml`` into a :class:`~cosim.world.network.RoadNetwork` (the model is described there):
the passenger edges, the largest strongly connected part of their successor graph, the polylines from junction
centre to junction centre, the projection and the search area of the import's ``.meta.json``."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from cosim.common.errors import UserError
from cosim.world.network import VCLASS, RoadNetwork, csr_lists


def net_location(path: Path) -> dict[str, str]:
    """The attributes of a SUMO net file's ``<location>`` element (its projection, offset and boundaries), read
    without loading the net (it comes first); empty if it has none."""
    import gzip

    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rb") as f:
        for _, el in ET.iterparse(f, events=("start",)):
            if el.tag == "location":
                return dict(el.attrib)
            if el.tag in ("edge", "junction"):  # past the header
                break
    return {}


def _read_meta(path: Path) -> dict:
    meta = path.with_name(path.name.replace(".net.xml", ".meta.json"))
    if meta.exists():
        try:
            return json.loads(meta.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
    return {}


def read_network(path: str | Path) -> RoadNetwork:
    """Load a SUMO ``.net.xml`` (optionally gzipped) into a :class:`RoadNetwork`.

    Raises :class:`UserError` for a missing, truncated or non-SUMO file, or one without a strongly
    connected set of passenger edges.
    """
    path = Path(path)
    if not path.exists():
        raise UserError("network file does not exist", file=str(path))
    import sumolib

    try:
        net = sumolib.net.readNet(str(path), withInternal=False, withPrograms=False, withLatestPrograms=False)
    except (ET.ParseError, Exception) as exc:  # sumolib raises xml.sax errors or others
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"not a readable SUMO network ({msg})", file=str(path)) from None
    edges = [e for e in net.getEdges(withInternal=False) if e.getFunction() != "internal" and e.allows(VCLASS)]
    if not edges:
        raise UserError("the network has no edges that passenger cars may use", file=str(path))
    pos = {e.getID(): i for i, e in enumerate(edges)}
    succ_lists: list[list[int]] = []
    for e in edges:
        nxt = []
        for o, conns in e.getOutgoing().items():
            j = pos.get(o.getID())
            if j is None:
                continue
            if any(c.getFromLane().allows(VCLASS) and c.getToLane().allows(VCLASS) for c in conns):
                nxt.append(j)
        succ_lists.append(sorted(set(nxt)))

    # largest strongly connected component of the edge successor graph
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    ptr, flat = csr_lists(succ_lists)
    adj = csr_matrix((np.ones(len(flat)), flat, ptr), shape=(len(edges), len(edges)))
    ncomp, labels = connected_components(adj, directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=ncomp)
    keep_label = int(np.argmax(sizes))
    keep = [i for i in range(len(edges)) if labels[i] == keep_label]
    if len(keep) < 2:
        raise UserError("the network has no strongly connected set of passenger edges "
                        "(a car could not drive around it)", file=str(path))
    remap = {old: new for new, old in enumerate(keep)}
    kept_edges = [edges[i] for i in keep]

    node_index: dict[str, int] = {}
    node_xy: list[tuple[float, float]] = []

    def nid(node) -> int:
        k = node.getID()
        if k not in node_index:
            node_index[k] = len(node_xy)
            x, y = node.getCoord()[:2]
            node_xy.append((float(x), float(y)))
        return node_index[k]

    from_node = np.empty(len(kept_edges), dtype=np.int32)
    to_node = np.empty(len(kept_edges), dtype=np.int32)
    shapes: list[np.ndarray] = []
    speed = np.empty(len(kept_edges))
    for i, e in enumerate(kept_edges):
        from_node[i] = nid(e.getFromNode())
        to_node[i] = nid(e.getToNode())
        pts = [tuple(p[:2]) for p in e.getShape()]
        a = node_xy[from_node[i]]
        b = node_xy[to_node[i]]
        if math.dist(a, pts[0]) > 1e-6:
            pts.insert(0, a)
        if math.dist(b, pts[-1]) > 1e-6:
            pts.append(b)
        arr = np.asarray(pts, dtype=np.float64)
        # drop repeated points so every segment has positive length
        keep_pt = np.concatenate([[True], np.hypot(*np.diff(arr, axis=0).T) > 1e-9])
        arr = arr[keep_pt]
        if len(arr) < 2:
            arr = np.vstack([arr, arr[-1] + 1e-3])
        shapes.append(arr)
        speed[i] = e.getSpeed()
    shape_ptr = np.zeros(len(shapes) + 1, dtype=np.int64)
    shape_ptr[1:] = np.cumsum([len(s) for s in shapes])
    shape_xy = np.vstack(shapes)
    cums = [np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(s, axis=0).T))]) for s in shapes]
    shape_cum = np.concatenate(cums)
    length = np.array([c[-1] for c in cums])

    succ_ptr, succ = csr_lists([[remap[j] for j in succ_lists[i] if j in remap] for i in keep])
    n_nodes = len(node_xy)
    out_lists: list[list[int]] = [[] for _ in range(n_nodes)]
    for i in range(len(kept_edges)):
        out_lists[from_node[i]].append(i)
    node_out_ptr, node_out = csr_lists(out_lists)

    proj = None
    offset = (0.0, 0.0)
    meta = _read_meta(path)
    if net.hasGeoProj():
        proj = net_location(path).get("projParameter")
        off = net.getLocationOffset()
        offset = (float(off[0]), float(off[1]))
    elif meta.get("proj"):
        proj = meta["proj"]
    area = (meta.get("search_area") or {}).get("bbox_xy")
    search_bbox = tuple(float(v) for v in area) if area else None
    ids = [None] * n_nodes
    for k, v in node_index.items():
        ids[v] = k
    return RoadNetwork(
        path=path, edge_ids=[e.getID() for e in kept_edges], from_node=from_node, to_node=to_node,
        length=length, speed_limit=speed, shape_ptr=shape_ptr, shape_xy=shape_xy, shape_cum=shape_cum,
        succ_ptr=succ_ptr, succ=succ, node_ids=ids, node_xy=np.asarray(node_xy), node_out_ptr=node_out_ptr,
        node_out=node_out, proj=proj, offset=offset, dropped_edges=len(edges) - len(kept_edges),
        search_bbox=search_bbox)
