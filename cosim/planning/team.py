"""Team coordination (``planner.team``): what team mates tell each other, and how a planner uses it.

Three modes, for every planner that reads :attr:`~cosim.planning.base.PlanView.team` (the built-ins ``mi`` and
``eig`` do; docs/method.md, "Team coordination", has the equations):

``"independent"`` (default)
    Each UAV plans on its own belief; team mates' positions enter only through κ (eq. 38). The paper's team.
``"sequential"``
    Every message also carries its sender's plan (its current edge, how far along it is, and the rest of its
    path: 4 bytes per edge id + 8), and each UAV keeps the latest plan it received from each team mate. UAVs
    that plan at the same tick plan in id order, and a plan made at that tick by a lower-id UAV within the comm
    radius counts as received. A planner treats its team mates' plans as looks that will happen and come back
    negative (z = 0): ``mi`` weighs the mass of their planned edges by the z = 0 likelihood (β inside, 1 − α
    outside, renormalised: each planned edge keeps about β of its mass), ``eig`` sweeps their frames through its
    look-ahead (as ``planner.coordinate`` did; ``coordinate = true`` is the same as ``team = "sequential"``).
``"partition"``
    A graph Voronoi partition of the road network by flying distance from each UAV (Durham, Carli, Frasca &
    Bullo, IEEE T-RO 2012; Cortés et al. 2004): each junction belongs to the UAV that reaches it first along the
    flight graph, each edge to the owner of its start junction. A UAV computes it when it plans, from its own
    position and the latest pose it received from each team mate (the message header carries it: no extra
    bytes). Its planner scores the mass in its own cell fully and the mass in other cells at
    ``planner.partition_weight``.

The messages' bytes are counted as before (the radio's accounting); the team state lives in
:class:`TeamState` (one per trial) and a planner sees it through :class:`TeamView`.
"""

from __future__ import annotations

from functools import cached_property

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.planning.base import TeamPlan
from cosim.world.network import RoadNetwork

TEAM_MODES = ("independent", "sequential", "partition")
#: the weight of the mass outside a UAV's own cell under ``"partition"`` (``planner.partition_weight``)
DEFAULT_PARTITION_WEIGHT = 0.25


@numba.njit(cache=True)
def _nearest_node(node_xy, x, y):  # pragma: no cover
    best, bd = 0, np.inf
    for v in range(node_xy.shape[0]):
        d = (node_xy[v, 0] - x) ** 2 + (node_xy[v, 1] - y) ** 2
        if d < bd:
            best, bd = v, d
    return best


@numba.njit(cache=True)
def voronoi_owners(node_out_ptr, node_out, to_node, length, sources, owners_of_sources):  # pragma: no cover
    """Multi-source Dijkstra on the flight graph (directed junction graph, edge lengths): for each junction, the
    source that reaches it first (``owners_of_sources[k]`` for source junction ``sources[k]``; ties to the
    earlier source) and the distance, m. Junctions no source reaches get owner -1."""
    V = node_out_ptr.shape[0] - 1
    dist = np.full(V, np.inf)
    owner = np.full(V, -1, dtype=np.int64)
    heap_d = np.empty(V + node_out.shape[0] + sources.shape[0])
    heap_v = np.empty(heap_d.shape[0], dtype=np.int64)
    n = 0
    for k in range(sources.shape[0]):
        v = sources[k]
        if dist[v] > 0.0:
            dist[v] = 0.0
            owner[v] = owners_of_sources[k]
            heap_d[n] = 0.0
            heap_v[n] = v
            n += 1  # (equal keys: the heap is a valid one already)
    done = np.zeros(V, dtype=np.bool_)
    while n > 0:
        d, v = heap_d[0], heap_v[0]  # pop the minimum
        n -= 1
        heap_d[0], heap_v[0] = heap_d[n], heap_v[n]
        c = 0
        while True:
            a, b, m = 2 * c + 1, 2 * c + 2, c
            if a < n and heap_d[a] < heap_d[m]:
                m = a
            if b < n and heap_d[b] < heap_d[m]:
                m = b
            if m == c:
                break
            heap_d[c], heap_d[m] = heap_d[m], heap_d[c]
            heap_v[c], heap_v[m] = heap_v[m], heap_v[c]
            c = m
        if done[v]:
            continue
        done[v] = True
        for q in range(node_out_ptr[v], node_out_ptr[v + 1]):
            e = node_out[q]
            w = to_node[e]
            nd = d + length[e]
            if nd < dist[w]:
                dist[w] = nd
                owner[w] = owner[v]
                heap_d[n], heap_v[n] = nd, w  # push
                c = n
                n += 1
                while c > 0:
                    p = (c - 1) // 2
                    if heap_d[p] <= heap_d[c]:
                        break
                    heap_d[p], heap_d[c] = heap_d[c], heap_d[p]
                    heap_v[p], heap_v[c] = heap_v[c], heap_v[p]
                    c = p
    return owner, dist


def edge_owners(net: RoadNetwork, xy: np.ndarray, uavs: np.ndarray) -> np.ndarray:
    """The graph Voronoi partition of ``net`` for UAVs ``uavs`` at ``xy (k, 2)``: int64 (E,), the UAV owning each
    edge (the owner of its start junction; -1 where no UAV reaches it). Each UAV starts from the junction nearest
    to it (ties between UAVs on one junction: the lower id)."""
    order = np.argsort(uavs, kind="stable")
    xy, uavs = np.asarray(xy, dtype=np.float64)[order], np.asarray(uavs, dtype=np.int64)[order]
    src = np.array([_nearest_node(net.node_xy, float(x), float(y)) for x, y in xy], dtype=np.int64)
    owner, _ = voronoi_owners(net.node_out_ptr, net.node_out, net.to_node, net.length, src, uavs)
    return owner[net.from_node]


class TeamState:
    """The team's coordination state in one trial: each UAV's latest plan from each team mate (``sequential``),
    and the latest pose it received from each (``partition``)."""

    def __init__(self, n_uavs: int, mode: str = "independent", partition_weight: float = DEFAULT_PARTITION_WEIGHT):
        if mode not in TEAM_MODES:
            raise ValueError(f"unknown team mode {mode!r}; expected one of {TEAM_MODES}")
        self.mode = mode
        self.partition_weight = float(partition_weight)
        self.inbox: list[dict[int, TeamPlan]] = [{} for _ in range(n_uavs)]
        self.poses: list[dict[int, tuple[float, np.ndarray]]] = [{} for _ in range(n_uavs)]
        self._planned_tick = np.full(n_uavs, -1, dtype=np.int64)

    @property
    def on(self) -> bool:
        """Messages carry plans (``sequential``)."""
        return self.mode == "sequential"

    def before_plan(self, i: int, tick: int, xy: np.ndarray, radius_m: float, plan_of) -> None:
        """UAV ``i`` is about to plan at ``tick``: the plans lower-id UAVs made at this tick within ``radius_m``
        (``xy`` (U, 2) the team's positions; ``plan_of(j)`` a UAV's :class:`TeamPlan` now) count as received."""
        if not self.on:
            return
        for j in np.flatnonzero(self._planned_tick[:i] == tick):
            if radius_m > 0 and np.hypot(*(xy[j] - xy[i])) <= radius_m:
                self.inbox[i][int(j)] = plan_of(int(j))

    def planned(self, i: int, tick: int) -> None:
        self._planned_tick[i] = tick

    def outgoing(self, plans: list[TeamPlan]) -> np.ndarray | None:
        """The bytes each message carries for its sender's plan (None unless ``sequential``)."""
        return np.array([4 * len(q.edges) + 8 for q in plans]) if self.on else None

    def deliver(self, t: float, delivered: np.ndarray, xyz: np.ndarray, plans: list[TeamPlan] | None) -> None:
        """A comms tick at ``t`` delivered ``delivered[j, i]``: receiver i now holds sender j's pose (``xyz[j]``)
        and, with plans, its plan."""
        pairs = list(zip(*np.nonzero(delivered)))
        if plans is not None:
            for j, i in pairs:
                self.inbox[int(i)][int(j)] = plans[int(j)]
        if self.mode == "partition":
            for j, i in pairs:
                self.poses[int(i)][int(j)] = (t, xyz[int(j)].copy())

    def received(self, i: int) -> dict[int, TeamPlan]:
        return dict(self.inbox[i])

    def view(self, i: int, net: RoadNetwork, xy_i: np.ndarray) -> "TeamView":
        """What UAV ``i`` (at ``xy_i``) knows of its team now."""
        return TeamView(self.mode, self.partition_weight, i, net, np.asarray(xy_i, dtype=np.float64)[:2],
                        dict(self.poses[i]))


class TeamView:
    """A planning UAV's view of its team (:attr:`~cosim.planning.base.PlanView.team`): the mode, the partition
    weight, the latest poses it received (``poses``: ``{uav: (t, xyz)}``) and, under ``"partition"``, its own cell
    (computed on first access)."""

    def __init__(self, mode: str, partition_weight: float, uav: int, net: RoadNetwork, xy: np.ndarray,
                 poses: dict[int, tuple[float, np.ndarray]]):
        self.mode = mode
        self.partition_weight = partition_weight
        self.uav = uav
        self.net = net
        self.xy = xy
        self.poses = poses

    @cached_property
    def owners(self) -> np.ndarray:
        """int64 (E,): the UAV each edge belongs to in this UAV's partition (itself and the team mates it heard)."""
        ids = [self.uav, *sorted(self.poses)]
        xy = [self.xy, *(self.poses[j][1][:2] for j in sorted(self.poses))]
        return edge_owners(self.net, np.asarray(xy, dtype=np.float64).reshape(-1, 2), np.asarray(ids))

    @cached_property
    def cell(self) -> np.ndarray:
        """bool (E,): the edges of this UAV's own cell (every edge outside ``"partition"``)."""
        if self.mode != "partition":
            return np.ones(self.net.n_edges, dtype=bool)
        return self.owners == self.uav

    @cached_property
    def edge_weight(self) -> np.ndarray:
        """float (E,): 1 in this UAV's cell, ``partition_weight`` elsewhere (all 1 outside ``"partition"``)."""
        return np.where(self.cell, 1.0, self.partition_weight)


def compile_kernels(net: RoadNetwork) -> None:
    """Compile (or load from numba's cache) the partition's kernels."""
    edge_owners(net, np.asarray([net.node_xy[0]]), np.zeros(1, dtype=np.int64))
