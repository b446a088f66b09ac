"""Road network: a SUMO ``.net.xml`` loaded into compact arrays that everything else shares.

Model
-----
The paper's map (§2.2) is a directed graph M = (V, E): vertices are junctions, edges road segments.
We keep the passenger-usable, non-internal SUMO edges of the largest strongly connected part of the
*edge successor graph* (edge a -> edge b when SUMO has a connection from a to b), so that a target
that follows the connections can never strand itself. U-turns exist exactly where SUMO has a
turnaround connection; a one-way street is never driven backwards.

Geometry: each edge's polyline runs from its from-junction's centre, along SUMO's edge shape, to its
to-junction's centre, so that consecutive edges meet and an edge's length ``length[e]`` includes the
half junctions at its ends (in SUMO the junction areas belong to internal edges). A position on the
network is ``(edge, s)``, with ``0 <= s <= length[edge]`` metres from the start of the polyline.

Successors are in CSR form: the successors of edge ``e`` are ``succ[succ_ptr[e]:succ_ptr[e+1]]``;
the out-edges of junction ``v`` (used by the UAVs, which fly and are not bound by turn
restrictions) are ``node_out[node_out_ptr[v]:node_out_ptr[v+1]]``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.common.errors import UserError
from cosim.common.structs import KernelStruct, Proxy, declare

VCLASS = "passenger"
LUT_STEP_M = 0.5  # resolution of the s -> (x, y) lookup table
SEGMENT_CELL_M = 20.0  # cell of the segment grid behind RoadNetwork.edges_near


class PositionTable(NamedTuple):
    """Per-edge samples of the polylines (see :attr:`RoadNetwork.lut`)."""

    ptr: np.ndarray  # int64[E+1] into x, y
    inv_step: np.ndarray  # float64[E]: samples per metre along each edge
    last: np.ndarray  # int64[E]: index of the last segment of each edge's samples
    x: np.ndarray
    y: np.ndarray


def csr_lists(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    ptr = np.zeros(len(lists) + 1, dtype=np.int64)
    ptr[1:] = np.cumsum([len(x) for x in lists])
    flat = np.fromiter((v for x in lists for v in x), dtype=np.int32, count=int(ptr[-1]))
    return ptr, flat


@dataclass(eq=False)
class RoadNetwork:
    """Arrays describing the drivable network (see the module docstring)."""

    path: Path
    edge_ids: list[str]
    from_node: np.ndarray  # int32[E]
    to_node: np.ndarray  # int32[E]
    length: np.ndarray  # float64[E], metres
    speed_limit: np.ndarray  # float64[E], m/s
    shape_ptr: np.ndarray  # int64[E+1] into shape_xy
    shape_xy: np.ndarray  # float64[M, 2]
    shape_cum: np.ndarray  # float64[M], distance from the start of its edge
    succ_ptr: np.ndarray  # int64[E+1]
    succ: np.ndarray  # int32[K]
    node_ids: list[str]
    node_xy: np.ndarray  # float64[V, 2]
    node_out_ptr: np.ndarray  # int64[V+1]
    node_out: np.ndarray  # int32[...]
    proj: str | None = None  # PROJ string, if the network is geo-referenced
    offset: tuple[float, float] = (0.0, 0.0)  # SUMO netOffset: net xy = projected xy + offset
    dropped_edges: int = 0  # passenger edges outside the largest strongly connected part
    search_bbox: tuple[float, float, float, float] | None = None  # the search area (net metres), if imported so
    index: dict[str, int] = field(init=False)

    def __post_init__(self) -> None:
        self.index = {eid: i for i, eid in enumerate(self.edge_ids)}
        lens = np.diff(self.shape_ptr)
        self._edge_of_point = np.repeat(np.arange(self.n_edges, dtype=np.int64), lens)
        self._edge_offset = np.concatenate([[0.0], np.cumsum(self.length)[:-1]])
        # non-decreasing global arc length over all polylines, for one searchsorted
        self._global_cum = self._edge_offset[self._edge_of_point] + self.shape_cum

    @cached_property
    def lut(self) -> "PositionTable":
        """The s -> (x, y) lookup table, built on first use.

        Every polyline is resampled at <= LUT_STEP_M spacing, so a polyline's corners are cut by less
        than LUT_STEP_M / 2 and straight parts are exact. Built vectorized, in chunks of points.
        """
        n_per = np.maximum(2, np.ceil(self.length / LUT_STEP_M).astype(np.int64) + 1)
        ptr = np.concatenate([[0], np.cumsum(n_per)]).astype(np.int64)
        step = self.length / (n_per - 1)
        total = int(ptr[-1])
        x = np.empty(total)
        y = np.empty(total)
        chunk = 1 << 20
        for a in range(0, total, chunk):
            k = np.arange(a, min(a + chunk, total))
            e = np.searchsorted(ptr, k, side="right") - 1
            xy = self.positions_exact(e, (k - ptr[e]) * step[e])
            x[k] = xy[:, 0]
            y[k] = xy[:, 1]
        return PositionTable(ptr=ptr, inv_step=(n_per - 1) / np.maximum(self.length, 1e-12), last=n_per - 2,
                             x=x, y=y)

    @cached_property
    def lut_bbox(self) -> np.ndarray:
        """``(E, 4)`` float64: (xmin, ymin, xmax, ymax) of each edge's lookup-table samples.

        Every point :meth:`positions` returns lies in its edge's box (it interpolates between two
        samples), so a footprint far from a box cannot contain any particle of that edge.
        """
        lut = self.lut
        seg = np.repeat(np.arange(self.n_edges), np.diff(lut.ptr))
        out = np.empty((self.n_edges, 4))
        out[:, 0] = np.full(self.n_edges, np.inf)
        out[:, 1] = np.inf
        out[:, 2] = -np.inf
        out[:, 3] = -np.inf
        np.minimum.at(out[:, 0], seg, lut.x)
        np.minimum.at(out[:, 1], seg, lut.y)
        np.maximum.at(out[:, 2], seg, lut.x)
        np.maximum.at(out[:, 3], seg, lut.y)
        return out

    @cached_property
    def lane_spans(self) -> list[tuple[float, float, float]]:
        """Per edge ``(length, head, middle)``, m: the polyline's length, its first segment (from the
        from-junction's centre to SUMO's lane start) and the part SUMO's lane covers (0 head and the whole length
        for a two-point polyline). Where a lane position maps onto our polyline (the traffic module)."""
        out = []
        for e in range(self.n_edges):
            L = float(self.length[e])
            pts = self.polyline(e)
            head = math.dist(self.node_xy[self.from_node[e]], pts[1]) if len(pts) > 2 else 0.0
            tail = math.dist(pts[-2], self.node_xy[self.to_node[e]]) if len(pts) > 2 else 0.0
            out.append((L, head, max(0.0, L - head - tail)))
        return out

    @cached_property
    def arrays(self) -> "NetArrays":
        """The network as the compiled kernels take it (:class:`NetArrays`), built on first use."""
        return make_net_arrays(self.arrays_fields)

    @cached_property
    def arrays_fields(self) -> tuple:
        """The fields of :attr:`arrays`, in :data:`NET_FIELDS` order (to build another struct over the same
        arrays: the belief worker makes its own)."""
        lut = self.lut
        return (np.ascontiguousarray(self.length, dtype=np.float64), np.cumsum(self.length), self.succ_ptr, self.succ,
                self.out_degree, self.lut_bbox, lut.ptr, lut.inv_step, lut.last, lut.x, lut.y,
                np.ascontiguousarray(self.node_xy, dtype=np.float64), self.node_out_ptr, self.node_out, self.to_node)

    # ----------------------------------------------------------------- sizes
    @property
    def n_edges(self) -> int:
        return len(self.edge_ids)

    @property
    def n_nodes(self) -> int:
        return len(self.node_ids)

    @cached_property
    def out_degree(self) -> np.ndarray:
        return np.diff(self.succ_ptr).astype(np.int64)

    @cached_property
    def total_length(self) -> float:
        return float(self.length.sum())

    @cached_property
    def bbox(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all edge polylines, metres."""
        xy = self.shape_xy
        return (float(xy[:, 0].min()), float(xy[:, 1].min()), float(xy[:, 0].max()), float(xy[:, 1].max()))

    @cached_property
    def size_m(self) -> float:
        """The network's size: the diagonal of its bounding box."""
        x0, y0, x1, y1 = self.bbox
        return math.hypot(x1 - x0, y1 - y0)

    # ----------------------------------------------------------- search area
    @property
    def area_bbox(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the search area: the box the network was imported for without its
        margin (``cosim import-osm --margin``), else the whole network's bounding box."""
        return self.search_bbox if self.search_bbox is not None else self.bbox

    @cached_property
    def area_size_m(self) -> float:
        """Map size: the diagonal of the search area (``comms.radius_frac`` and ``map_size_m`` use it)."""
        x0, y0, x1, y1 = self.area_bbox
        return math.hypot(x1 - x0, y1 - y0)

    @cached_property
    def in_area(self) -> np.ndarray:
        """bool[E]: edges in the search area (midpoint inside :attr:`area_bbox`); all of them without one."""
        if self.search_bbox is None:
            return np.ones(self.n_edges, dtype=bool)
        return area_mask(self, self.search_bbox)

    @cached_property
    def area_length(self) -> np.ndarray:
        """float64[E]: each edge's length inside the search area's edges, 0 for the margin's (prior weights)."""
        return np.where(self.in_area, self.length, 0.0)

    # -------------------------------------------------------------- geometry
    def positions(self, edge: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Ground points ``(..., 2)`` of network positions ``(edge, s)`` (vectorized, any shape).

        Uses the per-edge lookup table (samples every <= LUT_STEP_M metres along each edge): the
        polyline's corners are cut by less than LUT_STEP_M / 2; straight parts are exact.
        """
        lut = self.lut
        edge = np.asarray(edge, dtype=np.int64)
        f = np.asarray(s, dtype=np.float64) * lut.inv_step[edge]
        i = np.minimum(f.astype(np.int64), lut.last[edge])
        np.maximum(i, 0, out=i)
        t = np.clip(f - i, 0.0, 1.0)
        j = lut.ptr[edge] + i
        out = np.empty(edge.shape + (2,))
        x0 = lut.x.take(j)
        y0 = lut.y.take(j)
        out[..., 0] = x0 + t * (lut.x.take(j + 1) - x0)
        out[..., 1] = y0 + t * (lut.y.take(j + 1) - y0)
        return out

    def positions_exact(self, edge: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Ground points of ``(edge, s)`` on the exact polylines (slower than :meth:`positions`)."""
        edge = np.asarray(edge, dtype=np.int64)
        s = np.asarray(s, dtype=np.float64)
        g = self._edge_offset[edge] + np.clip(s, 0.0, self.length[edge])
        i = np.searchsorted(self._global_cum, g, side="right") - 1
        lo = self.shape_ptr[edge]
        hi = self.shape_ptr[edge + 1] - 2
        i = np.clip(i, lo, hi)
        p0 = self.shape_xy[i]
        p1 = self.shape_xy[i + 1]
        seg = self.shape_cum[i + 1] - self.shape_cum[i]
        t = np.where(seg > 0, (g - self._global_cum[i]) / np.where(seg > 0, seg, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)[..., None]
        return p0 + t * (p1 - p0)

    def polyline(self, e: int) -> np.ndarray:
        """The polyline ``(n, 2)`` of edge ``e``."""
        return self.shape_xy[self.shape_ptr[e]:self.shape_ptr[e + 1]]

    def successors(self, e: int) -> np.ndarray:
        return self.succ[self.succ_ptr[e]:self.succ_ptr[e + 1]]

    @cached_property
    def signals(self) -> tuple[np.ndarray, np.ndarray]:
        """Traffic lights: (bool (V,) the junctions with one, float (V,) its cycle, s), read from the net file's
        ``<junction type="traffic_light">`` and ``<tlLogic>`` elements on first use (imported cities keep lights
        only with ``--keep-tls`` or a guess: docs/import.md). A junction's light is the program named by its id
        (SUMO's default); a light without a program has a 90 s cycle."""
        lit = np.zeros(self.n_nodes, dtype=bool)
        cycle = np.zeros(self.n_nodes)
        index = {nid: i for i, nid in enumerate(self.node_ids)}
        programs: dict[str, float] = {}
        import gzip

        opener = gzip.open if str(self.path).endswith(".gz") else open
        with opener(self.path, "rb") as f:
            tl, total = None, 0.0
            for ev, el in ET.iterparse(f, events=("start", "end")):
                if ev == "start" and el.tag == "tlLogic":
                    tl, total = el.get("id"), 0.0
                elif ev == "end" and el.tag == "phase" and tl is not None:
                    total += float(el.get("duration", 0.0))
                elif ev == "end" and el.tag == "tlLogic":
                    programs.setdefault(tl, total)
                    tl = None
                elif ev == "end" and el.tag == "junction" and el.get("type") in ("traffic_light",
                                                                                 "traffic_light_right_on_red"):
                    i = index.get(el.get("id"))
                    if i is not None:
                        lit[i] = True
                if ev == "end" and el.tag in ("edge", "junction", "connection"):
                    el.clear()
        for nid, i in index.items():
            if lit[i]:
                cycle[i] = programs.get(nid, 90.0) or 90.0
        return lit, cycle

    @cached_property
    def reverse_edge(self) -> np.ndarray:
        """int64 (E,): each edge's reverse, the edge from its end junction back to its start (a two-way street's
        other direction; the shortest if there are several), or -1 (a one-way street)."""
        best: dict[tuple[int, int], int] = {}
        for e in np.argsort(self.length, kind="stable"):
            best.setdefault((int(self.from_node[e]), int(self.to_node[e])), int(e))
        return np.array([best.get((int(b), int(a)), -1) if a != b else -1
                         for a, b in zip(self.from_node, self.to_node)], dtype=np.int64)

    def out_edges(self, v: int) -> np.ndarray:
        return self.node_out[self.node_out_ptr[v]:self.node_out_ptr[v + 1]]

    def nearest_nodes(self, xy: np.ndarray) -> np.ndarray:
        """Indices of junctions ordered by distance from point ``xy``."""
        return np.argsort(self._node_distances(xy), kind="stable")

    def nearest_node(self, xy) -> int:
        """The junction nearest to point ``xy`` (the first of :meth:`nearest_nodes`, without sorting them all)."""
        return int(np.argmin(self._node_distances(xy)))

    def _node_distances(self, xy) -> np.ndarray:
        return np.hypot(self.node_xy[:, 0] - xy[0], self.node_xy[:, 1] - xy[1])

    def locate(self, xy: tuple[float, float], edge: int) -> float:
        """Arc length ``s`` on ``edge`` of the polyline point nearest to ``xy``."""
        pts = self.polyline(edge)
        cum = self.shape_cum[self.shape_ptr[edge]:self.shape_ptr[edge + 1]]
        a, b = pts[:-1], pts[1:]
        ab = b - a
        l2 = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", np.asarray(xy) - a, ab) / np.where(l2 > 0, l2, 1.0), 0.0, 1.0)
        proj = a + t[:, None] * ab
        k = int(np.argmin(np.hypot(*(proj - np.asarray(xy)).T)))
        return float(cum[k] + t[k] * math.sqrt(l2[k]))

    def edges_near(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """Boolean mask of the edges whose polyline passes within ``radius_m`` of any point in ``xy``.

        ``xy`` is ``(k, 2)``. Used for the collision cost κ_e of eq. 38. The segments are looked up in a
        uniform grid (:attr:`_segment_grid`, cells of ``SEGMENT_CELL_M``), so a query costs the segments
        near its points, not all of them; the answer is the exact test of every such segment.
        """
        xy = np.ascontiguousarray(np.atleast_2d(np.asarray(xy, dtype=float)))
        mask = np.zeros(self.n_edges, dtype=bool)
        if len(xy) == 0:
            return mask
        _edges_near(xy, float(radius_m), self._segments, self._segment_grid, mask)
        return mask

    @cached_property
    def _segment_grid(self):
        """Segments by grid cell (CSR over cells of ``SEGMENT_CELL_M``): a segment is listed in every cell its
        bounding box touches."""
        a, ab, _, _ = self._segments
        lo = np.minimum(a, a + ab)
        hi = np.maximum(a, a + ab)
        g0 = lo.min(axis=0) if len(a) else np.zeros(2)
        inv = 1.0 / SEGMENT_CELL_M
        span = (hi.max(axis=0) - g0) if len(a) else np.zeros(2)
        nx, ny = int(span[0] * inv) + 1, int(span[1] * inv) + 1
        i0 = ((lo - g0) * inv).astype(np.int64)
        i1 = ((hi - g0) * inv).astype(np.int64)
        cells, segs = [], []
        for s in range(len(a)):
            xs, ys = np.arange(i0[s, 0], i1[s, 0] + 1), np.arange(i0[s, 1], i1[s, 1] + 1)
            c = (ys[:, None] * nx + xs[None, :]).ravel()
            cells.append(c)
            segs.append(np.full(len(c), s, dtype=np.int64))
        cells = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        segs = np.concatenate(segs) if segs else np.zeros(0, np.int64)
        order = np.argsort(cells, kind="stable")
        ptr = np.zeros(nx * ny + 1, dtype=np.int64)
        np.add.at(ptr, cells + 1, 1)
        return float(g0[0]), float(g0[1]), inv, nx, ny, np.cumsum(ptr), segs[order]

    @cached_property
    def _segments(self):
        """All polyline segments: start points, vectors, squared lengths (>0) and their edge."""
        valid = self._edge_of_point[:-1] == self._edge_of_point[1:]
        a = self.shape_xy[:-1][valid]
        ab = self.shape_xy[1:][valid] - a
        l2 = np.einsum("ij,ij->i", ab, ab)
        return a, ab, np.where(l2 > 0, l2, 1.0), self._edge_of_point[:-1][valid]

    # ------------------------------------------------------------------- geo
    @cached_property
    def _transformer(self):
        if not self.proj:
            raise UserError("the network carries no projection (not geo-referenced)", file=str(self.path))
        import pyproj

        return pyproj.Proj(self.proj)

    @property
    def has_geo(self) -> bool:
        return bool(self.proj)

    def xy_to_lonlat(self, x, y):
        """Network metres -> (lon, lat) degrees (vectorized)."""
        x = np.asarray(x, dtype=float) - self.offset[0]
        y = np.asarray(y, dtype=float) - self.offset[1]
        lon, lat = self._transformer(x, y, inverse=True)
        return np.asarray(lon), np.asarray(lat)

    def lonlat_to_xy(self, lon, lat):
        """(lon, lat) degrees -> network metres (vectorized)."""
        x, y = self._transformer(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
        return np.asarray(x) + self.offset[0], np.asarray(y) + self.offset[1]

    # -------------------------------------------------------------- shortest paths
    @cached_property
    def _junction_graph(self):
        """The junction graph for shortest paths: a scipy CSR matrix of arc lengths (junction -> junction) and,
        sorted by the arcs' key ``from * V + to``, the keys and the edge of each arc: where several edges join
        the same two junctions, the shortest (the lowest index among equals)."""
        from scipy.sparse import csr_matrix

        V = self.n_nodes
        key = self.from_node.astype(np.int64) * V + self.to_node.astype(np.int64)
        order = np.lexsort((np.arange(self.n_edges), self.length, key))  # by key, then length, then index
        keys, first = np.unique(key[order], return_index=True)
        edge = order[first].astype(np.int32)
        # csgraph reads an explicit 0 as "no arc": a zero-length edge weighs a nanometre instead
        w = np.maximum(self.length[edge], 1e-9)
        return csr_matrix((w, (keys // V, keys % V)), shape=(V, V)), keys, edge

    def shortest_path_lengths(self, from_node: int) -> np.ndarray:
        """The length of a shortest path from junction ``from_node`` to every junction (``float64[V]``, m; inf
        where none leads), flown as :meth:`shortest_path` flies it."""
        from scipy.sparse.csgraph import dijkstra

        self._check_node(from_node)
        return dijkstra(self._junction_graph[0], directed=True, indices=int(from_node))

    def shortest_path(self, from_node: int, to_node: int) -> np.ndarray:
        """The edges of a shortest path by length from junction ``from_node`` to junction ``to_node``: ``int32``, a
        chain (each edge leaves the junction the one before it reaches; empty when the two are one junction).

        As a UAV flies (:meth:`out_edges`: any edge leaving a junction, no turn restrictions; cars follow
        :meth:`successors`). Where several edges join the same two junctions the path takes the shortest (the
        lowest index among equals). scipy's Dijkstra from ``from_node`` on the junction graph (built on first use;
        a call costs one search, about a millisecond on a few thousand edges). ``ValueError`` for a junction
        that is not in the network or, off the largest strongly connected part, one no path reaches.
        """
        from scipy.sparse.csgraph import dijkstra

        a, b = self._check_node(from_node), self._check_node(to_node)
        if a == b:
            return np.zeros(0, dtype=np.int32)
        graph, keys, edge = self._junction_graph
        dist, pred = dijkstra(graph, directed=True, indices=a, return_predecessors=True)
        if not np.isfinite(dist[b]):
            raise ValueError(f"no path from junction {a} to junction {b}")
        nodes = [b]
        while nodes[-1] != a:
            nodes.append(int(pred[nodes[-1]]))
        nodes.reverse()
        arcs = np.asarray(nodes[:-1], dtype=np.int64) * self.n_nodes + np.asarray(nodes[1:], dtype=np.int64)
        return edge[np.searchsorted(keys, arcs)]

    def _check_node(self, v) -> int:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or not 0 <= v < self.n_nodes:
            raise ValueError(f"not a junction of this network (0..{self.n_nodes - 1}): {v!r}")
        return int(v)

    # -------------------------------------------------------------- networkx
    def digraph(self):
        """networkx ``DiGraph`` of junctions; arc attribute ``edge`` (index) and ``length``.

        Where two SUMO edges join the same pair of junctions the shorter one is kept.
        """
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(range(self.n_nodes))
        for e in np.argsort(-self.length, kind="stable"):
            g.add_edge(int(self.from_node[e]), int(self.to_node[e]), edge=int(e), length=float(self.length[e]))
        return g


def area_mask(net: "RoadNetwork", box) -> np.ndarray:
    """bool[E]: the edges of ``net`` whose midpoint lies in ``box`` = (xmin, ymin, xmax, ymax), metres."""
    mid = net.positions_exact(np.arange(net.n_edges), net.length / 2.0)
    x0, y0, x1, y1 = box
    return (mid[:, 0] >= x0) & (mid[:, 0] <= x1) & (mid[:, 1] >= y0) & (mid[:, 1] <= y1)


def load_network(path: str | Path) -> RoadNetwork:
    """Load a SUMO ``.net.xml`` (optionally gzipped) into a :class:`RoadNetwork` (:func:`cosim.world.netfile.read_network`).

    Raises :class:`UserError` for a missing, truncated or non-SUMO file, or one without a strongly
    connected set of passenger edges.
    """
    from cosim.world.netfile import read_network

    return read_network(path)


@numba.njit(cache=True)
def _edges_near(xy, r, segments, grid, mask):  # pragma: no cover
    """Mark in ``mask`` the edges of the segments within ``r`` of any point (the grid's cells in reach);
    ``segments`` = (a, ab, l2s, seg_edge), ``grid`` = (g0x, g0y, inv, nx, ny, ptr, idx) (:attr:`RoadNetwork._segments`,
    :attr:`RoadNetwork._segment_grid`)."""
    a, ab, l2s, seg_edge = segments
    g0x, g0y, inv, nx, ny, ptr, idx = grid
    r2 = r * r
    for k in range(xy.shape[0]):
        px, py = xy[k, 0], xy[k, 1]
        cx0 = max(int((px - r - g0x) * inv), 0)
        cx1 = min(int((px + r - g0x) * inv), nx - 1)
        cy0 = max(int((py - r - g0y) * inv), 0)
        cy1 = min(int((py + r - g0y) * inv), ny - 1)
        for cy in range(cy0, cy1 + 1):
            for cx in range(cx0, cx1 + 1):
                c = cy * nx + cx
                for q in range(ptr[c], ptr[c + 1]):
                    s = idx[q]
                    if mask[seg_edge[s]]:
                        continue
                    t = ((px - a[s, 0]) * ab[s, 0] + (py - a[s, 1]) * ab[s, 1]) / l2s[s]
                    t = min(max(t, 0.0), 1.0)
                    dx = a[s, 0] + t * ab[s, 0] - px
                    dy = a[s, 1] + t * ab[s, 1] - py
                    if dx * dx + dy * dy < r2:
                        mask[seg_edge[s]] = True


# ------------------------------------------------------------------------------ for the kernels
#: the fields of :class:`NetArrays`, in order (the maker's tuple)
NET_FIELDS = ("length", "cum_len", "succ_ptr", "succ", "deg", "bbox", "lut_ptr", "lut_inv_step", "lut_last", "lut_x",
              "lut_y", "node_xy", "node_out_ptr", "node_out", "to_node")


class NetArraysType(KernelStruct):
    pass


class NetArrays(Proxy):
    """The road network as one kernel argument (:attr:`RoadNetwork.arrays`): ``length`` float64[E], ``cum_len``
    (its cumulative sum), the successors' CSR ``succ_ptr`` int64[E+1] / ``succ`` int32 with ``deg`` int64[E],
    the lookup table of :attr:`RoadNetwork.lut` (``lut_ptr``, ``lut_inv_step``, ``lut_last``, ``lut_x``,
    ``lut_y``) and its boxes ``bbox`` (E, 4), the junctions ``node_xy`` (V, 2) with their out-edges'
    CSR ``node_out_ptr`` / ``node_out``, and ``to_node`` int32[E]. Read with :func:`lut_point` and
    :func:`lut_segment` in kernels."""


declare(NetArraysType, NetArrays, NET_FIELDS)


@numba.njit(cache=True)
def make_net_arrays(fields):  # pragma: no cover
    """A :class:`NetArrays` from the tuple of its fields (in :data:`NET_FIELDS` order)."""
    return NetArrays(*fields)


@numba.njit(cache=True, inline="always")
def lut_segment(net, e, s):  # pragma: no cover
    """Where ``s`` metres along edge ``e`` falls in the lookup table of ``net`` (a :class:`NetArrays`, or the
    belief worker's by-value copy): ``(q, t)``, the sample before it (``net.lut_x[q]``) and the fraction towards
    the next one, both clamped to the edge. The one interpolation of :meth:`RoadNetwork.positions` in the
    kernels. (It reads the struct's fields at each call: taking them into a tuple of arrays first cost the
    camera frame 40-90 % more on the loop's thread, measured: numba counts references on every array it
    takes out of a tuple.)"""
    f = s * net.lut_inv_step[e]
    j = int(f)
    if j > net.lut_last[e]:
        j = net.lut_last[e]
    if j < 0:
        j = 0
    t = min(max(f - j, 0.0), 1.0)
    return net.lut_ptr[e] + j, t


@numba.njit(cache=True, inline="always")
def lut_point(net, e, s):  # pragma: no cover
    """The ground point ``(x, y)`` of ``s`` metres along edge ``e`` (:meth:`RoadNetwork.positions`)."""
    q, t = lut_segment(net, e, s)
    x = net.lut_x[q] + t * (net.lut_x[q + 1] - net.lut_x[q])
    y = net.lut_y[q] + t * (net.lut_y[q + 1] - net.lut_y[q])
    return x, y
