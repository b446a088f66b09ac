"""Route tables for the filters' motion models, from SUMO's router: a turn model and a next-hop table.

Both are plain arrays aligned with :class:`~cosim.world.network.RoadNetwork` (edge ``e`` is index ``e``,
its successors are ``succ[succ_ptr[e]:succ_ptr[e+1]]``, and ``k`` below indexes that CSR order), built
once per network and cached beside it (:func:`cache_path`).

Routing weights
---------------
Those of the ``trips`` target (:mod:`cosim.world.traffic`): SUMO's travel times on free-flow speeds
for SUMO's default passenger type with speed factor 1. All SUMO queries go through
:func:`router_routes` (a child process; only ``traffic.py`` imports libsumo).

Turn model (``filter.motion = "turn_model"``)
---------------------------------------------
Routes: a chain of ``R`` trips (``filter.turn_model_routes``, default ``DEFAULT_TURN_MODEL_ROUTES``)
drawn like the target's, d_0 ~ q, d_{i+1} ~ q(· | d_i) with q(d | o) ∝ area_length[d]·[d ≠ o]
(:func:`cosim.world.traffic.destination_weights`), from a fixed generator
(``numpy.random.default_rng(ROUTES_SEED)``: the table is a property of the network, the same for every
trial); route i is SUMO's fastest route (``simulation.findRoute``) from d_i to d_{i+1}, exactly what the
``trips`` target drives between those destinations. A pair with no route, or a route through edges
outside our network, is skipped and counted (``TurnModel.skipped_pairs``); the chain goes on from
d_{i+1} (the target would instead draw again from d_i: a difference only on nets with unreachable edges).

Counts: n_k = the number of times the turn ``e → succ[k]`` (``k`` in e's block) occurs as two consecutive
edges of a route. Every turn of the chained drive is inside some route: the turn out of a destination
is the first turn of the next trip. Smoothing: a uniform Dirichlet prior of λ = ``TURN_PRIOR`` (1: add
one) pseudo-turns per allowed turn,

    P(succ[k] | e) = (n_k + λ) / (Σ_{k' ∈ e} n_k' + λ · deg(e)),

so no allowed turn has probability 0 and an edge that no route crosses keeps the paper's uniform
model. ``cum`` holds the cumulative probabilities within each edge's block (the block's last is
exactly 1): with one uniform ``u``, the next edge is ``succ[ptr[e] + j]`` for the first ``j`` with
``u < cum[ptr[e] + j]``. It is a first-order model: it knows which way cars turn off each street, not
where a given car is going.

Next-hop table (``filter.motion = "destinations"``)
---------------------------------------------------
Arc costs, read from SUMO's router: τ(e) = the travel time of the one-edge route [e], and

    c(a → b) = T([a, b]) − τ(a)    (the connection's internal lane plus edge b, seconds),

for every turn of the network, where T is the travel time SUMO reports for its route from a to b. SUMO's
costs are additive over these (its Dijkstra adds each edge's and each connection's time), so the
fastest route from the end of e to d is a shortest path in the edge graph with arc weights c. A turn
SUMO does not route directly (no route, or a cheaper detour) lies on no fastest route and is left out
(counted in ``NextHopTable.dropped_arcs``).

Destinations: ``dest`` = every edge of the search area (every edge whose destination weight is
positive) when there are at most ``D_max`` of them (``filter.destinations_max``, default
``DEFAULT_MAX_DESTINATIONS`` = 2048), else ``D_max`` of them drawn uniformly without replacement with
``default_rng(ROUTES_SEED)`` (sorted). Its memory is 4·E·D bytes (≤ 8 KiB per edge).

    dist_j(e) = min over routes from the end of e to the end of dest_j of Σ c   (scipy Dijkstra on the
                reversed graph from every dest_j),
    next[e, j] = argmin_{b ∈ succ(e)} c(e → b) + dist_j(b)   (int32, the edge after e on that route),
    next[e, j] = ARRIVED (-1) if e = dest_j,   NO_ROUTE (-2) if dest_j cannot be reached from e.

A particle carries ``(e, s, v, j)``. When it passes the end of e it continues onto ``next[e, j]``
(carrying its overshoot); if e = dest_j it first draws a new j from

    P(j | e) = w_j · [dest_j ≠ e] / Σ_{j'} w_j' · [dest_j' ≠ e],    w_j = area_length[dest_j]

(``dest_cum``: normalised cumulative w, last exactly 1; draw again while dest_j = e), as the target
draws its next destination; on NO_ROUTE it draws a new j, as the target skips an unreachable one. With
a sampled ``dest`` the particles aim at the sample only, an approximation of q. A refreshed particle
draws j the same way.

Agreement with SUMO: at build time ``CHECK_PAIRS`` origin–destination pairs (origin ~ the destination
weights, destination ~ w) are routed by SUMO and by following the table (:func:`follow`);
``check_identical`` counts the identical routes, ``check_equal_cost`` those whose SUMO travel time is
equal (relative 1e-9). Exact ties (equal-length streets of a generated grid) may be broken differently
by SUMO's Dijkstra than by scipy's: then the table's route is as fast as SUMO's but not the same.

Cache
-----
``NAME.turn_model.rR.npz`` and ``NAME.next_hop.dD.npz`` beside a network of the cache folder
(``<cache>/routes/<stem>-<hash of its path>.…`` for a network elsewhere), written atomically. Each holds
its version stamp (kind, ``ROUTES_VERSION``, the SUMO version, its parameters) and the network's
identity (sha256 of the net file, and of our arrays: edge ids and successors). Reading one with another
stamp or built for another network is a :class:`~cosim.common.errors.UserError` naming the file
(delete it to rebuild).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cosim.common.atomic import temp_path
from cosim.common.errors import UserError
from cosim.world.cache import cache_dir, networks_dir
from cosim.world.network import RoadNetwork


def router_routes(net_path: str | Path, pairs: list[tuple[str, str]],
                  timeout_s: float = 900.0) -> list[tuple[list[str], float] | None]:
    """SUMO's fastest routes for ``pairs`` of edge ids on the net file ``net_path``, computed in a child process.

    Each answer is ``(edge ids from a to b, SUMO's travel time in seconds)`` or None (no route). The child
    runs its own SUMO (libsumo allows one simulation per process, and a trial's may be running here) with
    the routing weights of the ``trips`` target (:data:`cosim.world.traffic.ROUTER_TYPE`), so these are
    the routes that target drives.
    """
    with tempfile.TemporaryDirectory(prefix="cosim-router-") as work:
        job, out = Path(work) / "job.json", Path(work) / "routes.json"
        job.write_text(json.dumps({"net": str(net_path), "pairs": [[a, b] for a, b in pairs]}), encoding="utf-8")
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # the folder holding the cosim package
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        code = "from cosim.world.routes import router_child; router_child()"
        proc = subprocess.run([sys.executable, "-c", code, str(job), str(out)], capture_output=True, text=True,
                              timeout=timeout_s, env=env, cwd=work)
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"SUMO's router (child process) failed for {net_path}: {proc.stderr.strip()[-600:]}")
        answers = json.loads(out.read_text(encoding="utf-8"))
    return [None if r is None else (r[0], float(r[1])) for r in answers]


def router_child() -> None:
    """The child of :func:`router_routes`: ``argv[1]`` the job (net, pairs), ``argv[2]`` where the answers go."""
    from cosim.world.traffic import add_router_type, find_route, import_libsumo

    job = json.loads(Path(sys.argv[1]).read_text(encoding="utf-8"))
    ls = import_libsumo()
    ls.start(["sumo", "-n", job["net"], "--no-step-log", "true", "--no-warnings", "true",
              "--duration-log.disable", "true", "--begin", "0"])
    try:
        add_router_type(ls)
        answers = [find_route(ls, a, b) for a, b in job["pairs"]]
    finally:
        ls.close()
    Path(sys.argv[2]).write_text(json.dumps(answers), encoding="utf-8")


# scipy and cosim.world.traffic (traci) are imported where they are used: the scenario module imports the
# names below, and loading a scenario should not cost those imports

ROUTES_VERSION = 1
ROUTES_SEED = 26  # the tables' own generator: they are properties of the network, not of a trial
MOTION_MODELS = ("random_turns", "turn_model", "destinations")
DEFAULT_TURN_MODEL_ROUTES = 2000
DEFAULT_MAX_DESTINATIONS = 2048
TURN_PRIOR = 1.0  # λ: pseudo-turns per allowed turn
CHECK_PAIRS = 200
ARRIVED = -1
NO_ROUTE = -2
MIN_ARC_S = 1e-9  # scipy's Dijkstra needs positive weights
_CHUNK_CELLS = 1 << 20  # Dijkstra sources per call: at most this many float64 distances at once (8 MiB)


class TurnModel(NamedTuple):
    """P(next edge | edge), aligned with ``net.succ_ptr`` / ``net.succ`` (see the module docstring)."""

    ptr: np.ndarray  # int64[E+1], = net.succ_ptr
    succ: np.ndarray  # int32[K], = net.succ
    prob: np.ndarray  # float64[K]: P(succ[k] | e)
    cum: np.ndarray  # float64[K]: cumulative within each edge's block, last of a block = 1
    counts: np.ndarray  # int64[K]: turns counted in the routes
    routes: int  # routes counted
    skipped_pairs: int  # origin-destination pairs without a route (or through edges outside the network)


class NextHopTable(NamedTuple):
    """The first edge of the fastest route from the end of each edge to each destination (module docstring)."""

    dest: np.ndarray  # int32[D]: destination edges
    dest_index: np.ndarray  # int32[E]: j with dest[j] = e, -1 for an edge that is no destination
    next_edge: np.ndarray  # int32[E, D]: next[e, j], ARRIVED where e = dest[j], NO_ROUTE where unreachable
    dest_cum: np.ndarray  # float64[D]: normalised cumulative destination weights w_j, last = 1
    sampled: bool  # dest is a sample of the search area's edges (more than D_max of them)
    dropped_arcs: int  # turns SUMO does not route directly, left out of the graph
    check_pairs: int  # pairs routed by SUMO and by the table at build time
    check_identical: int  # ... with the same route
    check_equal_cost: int  # ... with the same travel time (ties broken differently count here too)
    build_s: float  # seconds the build took (SUMO's child process included)


# -------------------------------------------------------------------------- cache
def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".net.xml.gz", ".net.xml", ".xml.gz", ".xml"):
        if name.endswith(suffix):
            return name[:-len(suffix)]
    return path.stem


def cache_path(net: RoadNetwork, kind: str, tag: str) -> Path:
    """Where the table ``kind`` (``turn_model`` | ``next_hop``) with parameters ``tag`` of ``net`` is cached."""
    path = Path(net.path).resolve()
    name = f"{_stem(path)}.{kind}.{tag}.npz"
    if path.parent == networks_dir().resolve():
        return path.with_name(name)
    where = hashlib.sha256(str(path).encode()).hexdigest()[:12]
    return cache_dir() / "routes" / f"{_stem(path)}-{where}.{kind}.{tag}.npz"


def network_identity(net: RoadNetwork) -> dict[str, str]:
    """sha256 of the net file and of our arrays of it (edge ids, successors): what a cached table belongs to."""
    h = hashlib.sha256()
    with open(net.path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    a = hashlib.sha256("\n".join(net.edge_ids).encode())
    a.update(np.ascontiguousarray(net.succ_ptr, dtype="<i8").tobytes())
    a.update(np.ascontiguousarray(net.succ, dtype="<i4").tobytes())
    return {"net_sha256": h.hexdigest(), "arrays_sha256": a.hexdigest()}


def _stamp(kind: str, params: dict) -> dict:
    from cosim.world.traffic import sumo_version

    return {"kind": kind, "version": ROUTES_VERSION, "sumo": sumo_version(), "params": params}


def _save(path: Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    with temp_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)


def _load(path: Path, net: RoadNetwork, stamp: dict) -> tuple[dict[str, np.ndarray], dict] | None:
    """The arrays and meta of the cached table at ``path`` (None if there is none); raises a UserError
    naming the file for an unreadable one, another version stamp or another network."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in z.files if k != "meta"}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(f"not a readable route table ({exc}); delete it to rebuild", file=str(path)) from None
    got = meta.get("stamp")
    if got != stamp:
        raise UserError(f"route table with another version stamp ({json.dumps(got, sort_keys=True)}; this cosim "
                        f"expects {json.dumps(stamp, sort_keys=True)}): delete it to rebuild", file=str(path))
    ident = network_identity(net)
    if meta.get("network") != ident:
        raise UserError(f"route table built for another network ({meta.get('net_file')}, net sha256 "
                        f"{str((meta.get('network') or {}).get('net_sha256'))[:12]}…; {net.path} has "
                        f"{ident['net_sha256'][:12]}…): delete it to rebuild", file=str(path))
    return arrays, meta


def _cached(net: RoadNetwork, kind: str, tag: str, params: dict, cls, cache: bool, **fixed):
    """``(path, stamp, table)``: where the table ``kind`` lives, its version stamp, and the cached table
    (a ``cls`` with the ``fixed`` fields added) or None when it is not cached (or ``cache`` is off)."""
    stamp = _stamp(kind, params)
    path = cache_path(net, kind, tag)
    found = _load(path, net, stamp) if cache else None
    return path, stamp, None if found is None else cls(**fixed, **found[0], **found[1]["fields"])


def _store(path: Path, net: RoadNetwork, stamp: dict, table: tuple, skip: tuple[str, ...] = ()) -> None:
    """Cache ``table`` (a NamedTuple): its arrays (but ``skip``) as arrays, its other fields in the meta."""
    d = table._asdict()
    arrays = {k: v for k, v in d.items() if isinstance(v, np.ndarray) and k not in skip}
    fields = {k: v for k, v in d.items() if not isinstance(v, np.ndarray)}
    _save(path, arrays, {"stamp": stamp, "network": network_identity(net), "net_file": str(net.path),
                         "fields": fields})


# ---------------------------------------------------------------------- helpers
def _destination_chain(net: RoadNetwork, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n + 1`` destinations d_0, d_1, ... drawn like the trips target's: q(d | o) ∝ weight, d ≠ o."""
    from cosim.world.traffic import destination_weights, draw_destination

    cum = np.cumsum(destination_weights(net))
    out: list[int] = []
    while len(out) <= n:
        d = draw_destination(cum, rng)
        if not out or d != out[-1]:
            out.append(d)
    return np.asarray(out, dtype=np.int64)


def _indices(net: RoadNetwork, edges: list[str]) -> list[int] | None:
    idx = [net.index.get(e, -1) for e in edges]
    return None if min(idx) < 0 else idx


class _Slots:
    """The CSR slot ``k`` of every turn of a route (``succ[k]`` = the next edge, in the block of the edge)."""

    def __init__(self, net: RoadNetwork):
        self.E = net.n_edges
        self.keys = np.repeat(np.arange(self.E, dtype=np.int64), np.diff(net.succ_ptr)) * self.E + net.succ
        self.order = np.argsort(self.keys, kind="stable")

    def __call__(self, route: list[int]) -> np.ndarray | None:
        """int64 slots of the turns of ``route`` (edge indices), None if it makes a turn the network lacks."""
        r = np.asarray(route, dtype=np.int64)
        pk = r[:-1] * self.E + r[1:]
        pos = np.searchsorted(self.keys, pk, sorter=self.order)
        slot = self.order[np.minimum(pos, len(self.keys) - 1)]
        return slot if np.all(self.keys[slot] == pk) else None


def _block_cumsum(prob: np.ndarray, ptr: np.ndarray) -> np.ndarray:
    """Cumulative sums of ``prob`` within each CSR block, each block's last set to exactly 1."""
    cum = np.cumsum(prob)
    starts = ptr[:-1]
    deg = np.diff(ptr)
    before = np.where(starts > 0, cum[np.maximum(starts - 1, 0)], 0.0)
    cum -= np.repeat(before, deg)
    ends = ptr[1:][deg > 0] - 1
    cum[ends] = 1.0
    return cum


# ------------------------------------------------------------------- turn model
def turn_model(net: RoadNetwork, routes: int = DEFAULT_TURN_MODEL_ROUTES, *, cache: bool = True) -> TurnModel:
    """The turn model of ``net`` from ``routes`` SUMO routes (module docstring), from its cache or built
    (and cached). Raises :class:`UserError` naming the cache file if it is from another network or version."""
    routes = _at_least_one("routes", routes)
    path, stamp, found = _cached(net, "turn_model", f"r{routes}", {"routes": routes, "prior": TURN_PRIOR,
                                 "seed": ROUTES_SEED}, TurnModel, cache, ptr=net.succ_ptr, succ=net.succ)
    if found is not None:
        return found
    chain = _destination_chain(net, routes, np.random.default_rng(ROUTES_SEED))
    ids = net.edge_ids
    answers = router_routes(net.path, [(ids[a], ids[b]) for a, b in zip(chain[:-1], chain[1:])])
    slots = _Slots(net)
    counts = np.zeros(len(net.succ), dtype=np.int64)
    skipped = 0
    for ans in answers:
        idx = _indices(net, ans[0]) if ans is not None else None
        k = slots(idx) if idx is not None else None
        if k is None:  # no route, or one through edges or turns our network does not have
            skipped += 1
            continue
        np.add.at(counts, k, 1)
    deg = np.diff(net.succ_ptr)
    total = np.bincount(np.repeat(np.arange(net.n_edges), deg), weights=counts, minlength=net.n_edges)
    prob = (counts + TURN_PRIOR) / np.repeat(total + TURN_PRIOR * deg, deg)
    tm = TurnModel(ptr=net.succ_ptr, succ=net.succ, prob=prob, cum=_block_cumsum(prob, net.succ_ptr), counts=counts,
                   routes=len(answers) - skipped, skipped_pairs=skipped)
    if cache:
        _store(path, net, stamp, tm, skip=("ptr", "succ"))
    return tm


def _at_least_one(name: str, value: int) -> int:
    value = int(value)
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return value


# --------------------------------------------------------------- next-hop table
def _arc_costs(net: RoadNetwork, answers: list, ids: list[str]) -> tuple[np.ndarray, np.ndarray, int]:
    """τ(e) for every edge and c(a -> b) for every CSR slot (NaN where SUMO does not route the turn directly),
    from the answers to the pairs (e, e) for every e, then (a, succ[k]) for every k."""
    E = net.n_edges
    tau = np.array([a[1] if a is not None else math.nan for a in answers[:E]])
    src = np.repeat(np.arange(E), np.diff(net.succ_ptr))
    cost = np.full(len(net.succ), math.nan)
    for k, (a, b, ans) in enumerate(zip(src, net.succ, answers[E:E + len(net.succ)])):
        if ans is not None and ans[0] == [ids[a], ids[b]]:
            cost[k] = max(ans[1] - tau[a], MIN_ARC_S)
    return tau, cost, int(np.count_nonzero(np.isnan(cost)))


def _next_hops(net: RoadNetwork, cost: np.ndarray, dest: np.ndarray) -> np.ndarray:
    """``next[e, j]`` (module docstring) by Dijkstra from every destination on the reversed edge graph."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    E = net.n_edges
    src = np.repeat(np.arange(E, dtype=np.int32), np.diff(net.succ_ptr))
    ok = ~np.isnan(cost)
    # reversed graph: an arc b -> a for each turn a -> b; the predecessor of e towards a source dest_j in it
    # is the successor of e on the forward route to dest_j
    rev = csr_matrix((cost[ok], (net.succ[ok], src[ok])), shape=(E, E))
    out = np.empty((E, len(dest)), dtype=np.int32)
    chunk = max(1, _CHUNK_CELLS // E)
    for a in range(0, len(dest), chunk):
        js = dest[a:a + chunk]
        dist, pred = dijkstra(rev, directed=True, indices=js, return_predecessors=True)
        hop = np.where(np.isinf(dist), NO_ROUTE, pred).astype(np.int32)
        hop[np.arange(len(js)), js] = ARRIVED
        out[:, a:a + chunk] = hop.T
    return out


def follow(table: NextHopTable, origin: int, dest_edge: int) -> list[int]:
    """The route the table gives from ``origin`` to the destination edge ``dest_edge`` (both included);
    [] if there is none."""
    j = int(table.dest_index[dest_edge])
    if j < 0:
        raise ValueError(f"edge {dest_edge} is not a destination of this table")
    route = [int(origin)]
    while route[-1] != dest_edge:
        nxt = int(table.next_edge[route[-1], j])
        if nxt < 0 or len(route) > table.next_edge.shape[0]:
            return []
        route.append(nxt)
    return route


def destinations(net: RoadNetwork, max_destinations: int = DEFAULT_MAX_DESTINATIONS, *,
                 cache: bool = True) -> NextHopTable:
    """The next-hop table of ``net`` for at most ``max_destinations`` destination edges (module docstring),
    from its cache or built (and cached). Raises :class:`UserError` naming the cache file if it is from
    another network or version."""
    import time

    from cosim.world.traffic import destination_weights

    D_max = _at_least_one("max_destinations", max_destinations)
    path, stamp, found = _cached(net, "next_hop", f"d{D_max}", {"max_destinations": D_max, "seed": ROUTES_SEED,
                                 "check_pairs": CHECK_PAIRS}, NextHopTable, cache)
    if found is not None:
        return found
    t0 = time.perf_counter()
    rng = np.random.default_rng(ROUTES_SEED)
    weight = destination_weights(net)
    area = np.flatnonzero(weight > 0).astype(np.int32)
    sampled = len(area) > D_max
    dest = np.sort(rng.choice(area, D_max, replace=False)).astype(np.int32) if sampled else area
    w = weight[dest]
    dest_cum = np.cumsum(w) / w.sum()
    dest_cum[-1] = 1.0
    dest_index = np.full(net.n_edges, -1, dtype=np.int32)
    dest_index[dest] = np.arange(len(dest), dtype=np.int32)
    # the pairs SUMO answers: (e, e) for τ, every turn for c, then the check pairs
    ids = net.edge_ids
    src = np.repeat(np.arange(net.n_edges), np.diff(net.succ_ptr))
    cum_all = np.cumsum(weight)
    origins = np.searchsorted(cum_all, rng.random(CHECK_PAIRS) * cum_all[-1], side="right")
    targets = dest[np.searchsorted(dest_cum, rng.random(CHECK_PAIRS), side="right").clip(0, len(dest) - 1)]
    checks = [(int(o), int(d)) for o, d in zip(np.minimum(origins, net.n_edges - 1), targets)]
    pairs = [(e, e) for e in ids] + [(ids[a], ids[b]) for a, b in zip(src, net.succ)] + \
        [(ids[o], ids[d]) for o, d in checks]
    answers = router_routes(net.path, pairs)
    tau, cost, dropped = _arc_costs(net, answers, ids)
    table = _next_hops(net, cost, dest)
    res = NextHopTable(dest=dest, dest_index=dest_index, next_edge=table, dest_cum=dest_cum, sampled=sampled,
                       dropped_arcs=dropped, check_pairs=0, check_identical=0, check_equal_cost=0, build_s=0.0)
    slots = _Slots(net)
    identical = equal = n_checked = 0
    for (o, d), ans in zip(checks, answers[net.n_edges + len(net.succ):]):
        if ans is None:
            continue
        n_checked += 1
        mine = follow(res, o, d)
        identical += mine == _indices(net, ans[0])
        if mine:  # SUMO's travel time of the table's route: τ(o) plus its turns' costs
            t = tau[o] + float(np.sum(cost[slots(mine)]))
            equal += math.isclose(t, ans[1], rel_tol=1e-9, abs_tol=1e-9)
    res = res._replace(check_pairs=n_checked, check_identical=identical, check_equal_cost=equal,
                       build_s=time.perf_counter() - t0)
    if cache:
        _store(path, net, stamp, res)
    return res
