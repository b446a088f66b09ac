"""The paper's planner (§4): the C_opt information cost, collision cost, and P-edge paths.

A UAV flies over the junction graph: from junction ``v`` it may take any out-edge of ``v``
(``net.out_edges(v)``); turn restrictions (``net.succ``) bind the car, not a flying UAV, but an
edge's direction does. A plan is a chain of directed edges starting at the UAV's junction.

:class:`MIPlanner` (registered as ``"mi"``): per-edge cost I_e + κ_e (eq. 37–38) from the UAV's own
edge pmf, and the exact minimum-cost *path* of ``horizon_edges`` edges (eq. 39). The paper says it
runs Dijkstra, but Dijkstra finds shortest paths to a destination, not the cheapest path of a fixed
number of edges; with P ≤ 5 the exact minimiser is cheap to find by enumeration with
branch-and-bound (:func:`best_path`), so we solve eq. 39 as written.

``edge_target``: ``"edge"`` (default) is eq. 37 as printed: each edge's mass aims at C_opt.
``"path"`` follows the author's public code: each edge aims at C_opt / P, so the P edges of a path
together cover C_opt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cosim.agents.sensor import binary_mi, c_opt  # noqa: F401 - eq. 35-36 and the sensor's MI, re-exported
from cosim.planning.base import Planner, PlannerContext, PlanView
from cosim.world.network import RoadNetwork

#: relative tolerance under which two path costs count as a tie
TIE_RTOL = 1e-12

EDGE_TARGETS = ("edge", "path")


# ------------------------------------------------------------------------------------ eq. 37–38
def edge_costs(mass: np.ndarray, target: float, kappa_mask: np.ndarray, collision_cost: float) -> np.ndarray:
    """Per-edge planning cost I_e + κ_e (eq. 37 and 38).

    .. math:: \\mathcal{I}_e = \\left|\\sum_{k:\\theta^k\\in e} w^k - \\text{target}\\right|, \\qquad
              \\kappa_e = c \\text{ if } e \\text{ meets a collision ball, else } 0

    Parameters
    ----------
    mass : float[E]
        The UAV's edge pmf (particle weight per edge; sums to 1).
    target : float
        C_opt (``edge_target="edge"``) or C_opt / P (``edge_target="path"``).
    kappa_mask : bool[E]
        Edges that pass within the collision radius of another UAV (``RoadNetwork.edges_near``).
    collision_cost : float
        The constant c of eq. 38 (≥ 0).

    Returns
    -------
    float[E]
        Non-negative edge costs.
    """
    mass = np.asarray(mass, dtype=float)
    kappa_mask = np.asarray(kappa_mask, dtype=bool)
    if mass.shape != kappa_mask.shape or mass.ndim != 1:
        raise ValueError(f"mass {mass.shape} and kappa_mask {kappa_mask.shape} must be equal 1-d shapes")
    if collision_cost < 0:
        raise ValueError(f"collision_cost={collision_cost!r} must be >= 0")
    return np.abs(mass - target) + np.where(kappa_mask, float(collision_cost), 0.0)


# ---------------------------------------------------------------------------------------- eq. 39
def best_path(net: RoadNetwork, start_node: int, costs: np.ndarray, horizon: int,
              rng: np.random.Generator) -> np.ndarray:
    """Exact minimum-cost path of ``horizon`` edges from ``start_node`` (eq. 39).

    minimize Σ_{e∈P} (κ_e + I_e) subject to P forming a path: a chain of directed edges
    e_1 … e_P (``from_node[e_{i+1}] == to_node[e_i]``, ``from_node[e_1] == start_node``) whose
    vertices v_0 … v_P are all distinct except that v_P may equal v_0 (paper §4). If no path of
    ``horizon`` edges exists, the longest possible one of minimum cost is returned (empty if the
    junction has no out-edges); a path that returns to the start cannot be extended, so such a
    closed path shorter than ``horizon`` competes only when no full-length path exists.

    Depth-first enumeration with branch-and-bound (valid because costs are ≥ 0). Costs equal
    within ``TIE_RTOL`` relative are ties, broken uniformly with ``rng``.

    Parameters
    ----------
    net : RoadNetwork
    start_node : int
        Junction index where the UAV is.
    costs : float[E]
        Non-negative edge costs (:func:`edge_costs`).
    horizon : int
        P ≥ 1, the number of edges.
    rng : numpy.random.Generator

    Returns
    -------
    int32[k]
        Edge indices, k = horizon unless no such path exists.
    """
    if horizon < 1:
        raise ValueError(f"horizon={horizon!r} must be >= 1")
    costs = np.asarray(costs, dtype=float)
    if costs.shape != (net.n_edges,):
        raise ValueError(f"costs has shape {costs.shape}, expected ({net.n_edges},)")
    if np.any(costs < 0) or not np.all(np.isfinite(costs)):
        raise ValueError("edge costs must be finite and >= 0 (branch-and-bound relies on it)")
    start = int(start_node)
    ptr, out_all, to_all = net.node_out_ptr, net.node_out, net.to_node
    cache: dict[int, tuple[list[int], list[int], list[float]]] = {}

    def outs(v: int) -> tuple[list[int], list[int], list[float]]:
        got = cache.get(v)
        if got is None:
            es = out_all[ptr[v]:ptr[v + 1]]
            got = (es.tolist(), to_all[es].tolist(), costs[es].tolist())
            cache[v] = got
        return got

    best_len = 0
    best_cost = math.inf
    cands: list[tuple[float, list[int]]] = []  # (cost, path) of length best_len within tolerance
    edges: list[int] = []
    visited = {start}

    def consider(c: float) -> None:
        nonlocal best_len, best_cost, cands
        k = len(edges)
        if k > best_len or (k == best_len and c < best_cost - TIE_RTOL * best_cost):
            best_len, best_cost, cands = k, c, [(c, edges.copy())]
        elif k == best_len and c <= best_cost + TIE_RTOL * best_cost:
            cands.append((c, edges.copy()))
            best_cost = min(best_cost, c)

    def dfs(v: int, c: float) -> None:
        depth = len(edges)
        if depth == horizon:
            consider(c)
            return
        extended = False
        for e, w, ce in zip(*outs(v)):
            if w in visited and w != start:
                continue  # a vertex may repeat only as the final return to the start
            extended = True
            nc = c + ce
            if best_len == horizon and nc > best_cost + TIE_RTOL * best_cost:
                continue  # bound: costs are >= 0, so this branch cannot beat the best full path
            edges.append(e)
            if w == start:  # closed path: it cannot be extended, so it ends here (maybe short)
                consider(nc)
            else:
                visited.add(w)
                dfs(w, nc)
                visited.discard(w)
            edges.pop()
        if not extended:
            consider(c)  # dead end before the horizon: a maximal shorter path

    dfs(start, 0.0)
    if best_len == 0:
        return np.empty(0, dtype=np.int32)
    tol = TIE_RTOL * best_cost
    ties = [p for c, p in cands if c <= best_cost + tol]
    pick = ties[int(rng.integers(len(ties)))] if len(ties) > 1 else ties[0]
    return np.asarray(pick, dtype=np.int32)


# ------------------------------------------------------------------------------------- planner
class MIPlanner(Planner):
    """The paper's planner: :func:`best_path` over :func:`edge_costs` (eq. 37–39).

    ``collision_cost`` defaults to 10. Every I_e ≤ max(C_opt, 1 − C_opt) < 1, so for P ≤ 5 a
    path's information cost is below 5 < 10: one flagged edge always costs more than any
    difference in information, i.e. c > P·max I_e (the requirement of eq. 38 applied to a path).
    """

    uses_belief = True

    @dataclass(frozen=True)
    class Settings:
        """``[planner]`` keys of the paper's planner."""

        edge_target: str = "edge"  #: "edge": |w - C_opt| (eq. 37) | "path": |w - C_opt / P| (the author's code)
        collision_cost: float = 10.0  #: c of eq. 38

        def problems(self):
            if self.edge_target not in EDGE_TARGETS:
                yield "edge_target", f"must be 'edge' (eq. 37) or 'path' (C_opt / P); got {self.edge_target!r}"
            if self.collision_cost < 0:
                yield "collision_cost", f"must be >= 0, got {self.collision_cost:g}"

    def __init__(self, ctx: PlannerContext):
        super().__init__(ctx)
        st = ctx.settings if ctx.settings is not None else self.Settings()
        if ctx.horizon_edges < 1:
            raise ValueError(f"horizon_edges={ctx.horizon_edges!r} must be >= 1")
        self.horizon = int(ctx.horizon_edges)
        self.edge_target = st.edge_target
        self.collision_cost = float(st.collision_cost)
        self.c_opt = ctx.c_opt
        self.target = self.c_opt if self.edge_target == "edge" else self.c_opt / self.horizon

    def costs(self, pmf: np.ndarray, kappa_mask: np.ndarray) -> np.ndarray:
        return edge_costs(pmf, self.target, kappa_mask, self.collision_cost)

    def path(self, node: int, pmf: np.ndarray | None, kappa_mask: np.ndarray) -> np.ndarray:
        """The plan from junction ``node`` for edge pmf ``pmf`` and collision mask ``kappa_mask``."""
        if pmf is None:
            raise ValueError("the 'mi' planner needs the UAV's edge pmf")
        return best_path(self.net, node, self.costs(pmf, kappa_mask), self.horizon, self.rng)

    def plan(self, view: PlanView) -> np.ndarray:
        return self.path(view.node, view.pmf, view.kappa)
