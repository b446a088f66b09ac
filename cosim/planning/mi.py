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

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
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
    found = _best_paths(int(start_node), net.node_out_ptr, net.node_out, net.to_node, costs, _NO_MASK, 0.0, 0.0,
                        int(horizon))
    return _pick(found, rng)


_NO_MASK = np.zeros(0, dtype=np.bool_)


def _pick(found, rng: np.random.Generator) -> np.ndarray:
    """One of the tied best paths :func:`_best_paths` found, uniformly with ``rng`` (no draw for one)."""
    paths, lens, n = found
    if n == 0:
        return np.empty(0, dtype=np.int32)
    r = int(rng.integers(n)) if n > 1 else 0  # ties broken uniformly with the planner's own stream
    return paths[r, :lens[r]].astype(np.int32)


@numba.njit(cache=True)
def _best_paths(start, ptr, node_out, to_node, costs, kappa, target, collision_cost, horizon):  # pragma: no cover
    """The depth-first enumeration of :func:`best_path` (out-edges in ``node_out`` order, branch-and-bound on
    the best full path's cost, ties within ``TIE_RTOL``): the tied minimum-cost paths of the greatest length
    found, in the order the enumeration met them, as ``(paths (n, horizon), lengths (n,), n)``; n = 0 when the
    junction has no out-edge. Edge costs are ``costs[e]``, or with a ``kappa`` mask (non-empty) those of
    :func:`edge_costs` of ``costs`` (the pmf), ``target`` and ``collision_cost``, computed as edges are met."""
    lazy = kappa.shape[0] > 0
    n_nodes = ptr.shape[0] - 1
    visited = np.zeros(n_nodes, dtype=np.bool_)
    visited[start] = True
    path = np.empty(horizon, dtype=np.int64)
    node_at = np.empty(horizon + 1, dtype=np.int64)
    cost_at = np.empty(horizon + 1)
    it = np.empty(horizon + 1, dtype=np.int64)
    ext = np.zeros(horizon + 1, dtype=np.bool_)
    cap = 16
    cand_path = np.empty((cap, horizon), dtype=np.int64)
    cand_cost = np.empty(cap)
    n_cand = 0
    best_len = 0
    best_cost = np.inf
    d = 0
    node_at[0] = start
    cost_at[0] = 0.0
    it[0] = ptr[start]
    while d >= 0:
        k = -1  # the length of a path to consider now, if any
        c = 0.0
        if d == horizon:  # a full path
            k, c = d, cost_at[d]
        elif it[d] < ptr[node_at[d] + 1]:
            q = it[d]
            it[d] += 1
            e = node_out[q]
            w = to_node[e]
            if visited[w] and w != start:
                continue  # a vertex may repeat only as the final return to the start
            ext[d] = True
            ce = (abs(costs[e] - target) + (collision_cost if kappa[e] else 0.0)) if lazy else costs[e]
            nc = cost_at[d] + ce
            if best_len == horizon and nc > best_cost + TIE_RTOL * best_cost:
                continue  # bound: costs are >= 0, so this branch cannot beat the best full path
            path[d] = e
            if w == start:  # closed path: it cannot be extended, so it ends here (maybe short)
                k, c = d + 1, nc
            else:
                visited[w] = True
                d += 1
                node_at[d] = w
                cost_at[d] = nc
                it[d] = ptr[w]
                ext[d] = False
                continue
        elif not ext[d]:
            k, c = d, cost_at[d]  # a dead end before the horizon: a maximal shorter path
        if k >= 0:  # consider the path path[:k] of cost c
            new_best = k > best_len or (k == best_len and c < best_cost - TIE_RTOL * best_cost)
            if new_best or (k == best_len and c <= best_cost + TIE_RTOL * best_cost):
                if new_best:
                    best_len, best_cost, n_cand = k, c, 0
                else:
                    best_cost = min(best_cost, c)
                if n_cand == cap:
                    cap *= 2
                    grown = np.empty((cap, horizon), dtype=np.int64)
                    grown[:n_cand] = cand_path[:n_cand]
                    cand_path = grown
                    grown_c = np.empty(cap)
                    grown_c[:n_cand] = cand_cost[:n_cand]
                    cand_cost = grown_c
                cand_path[n_cand, :k] = path[:k]
                cand_cost[n_cand] = c
                n_cand += 1
        if d == horizon or it[d] >= ptr[node_at[d] + 1]:  # this junction is done: back up
            if d > 0:
                visited[node_at[d]] = False
            d -= 1
    if best_len == 0:
        return cand_path[:0], np.zeros(0, dtype=np.int64), 0
    tol = TIE_RTOL * best_cost
    keep = np.zeros(n_cand, dtype=np.bool_)
    n = 0
    for r in range(n_cand):
        if cand_cost[r] <= best_cost + tol:
            keep[r] = True
            n += 1
    out = np.empty((n, horizon), dtype=np.int64)
    m = 0
    for r in range(n_cand):
        if keep[r]:
            out[m] = cand_path[r]
            m += 1
    return out, np.full(n, best_len, dtype=np.int64), n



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

    def target_for(self, c_opt: float) -> float:
        """The mass each edge aims at for a camera whose C_opt is ``c_opt``: C_opt (eq. 37), or C_opt / P."""
        return c_opt if self.edge_target == "edge" else c_opt / self.horizon

    def costs(self, pmf: np.ndarray, kappa_mask: np.ndarray, c_opt: float | None = None) -> np.ndarray:
        """I_e + κ_e (eq. 37-38) for the camera's ``c_opt`` (default: at cruise altitude)."""
        target = self.target if c_opt is None else self.target_for(c_opt)
        return edge_costs(pmf, target, kappa_mask, self.collision_cost)

    def path(self, node: int, pmf: np.ndarray | None, kappa_mask: np.ndarray, c_opt: float | None = None) -> np.ndarray:
        """The plan from junction ``node`` for edge pmf ``pmf`` and collision mask ``kappa_mask``:
        :func:`best_path` over :meth:`costs` (for the camera's ``c_opt``, default: at cruise altitude), in one
        compiled call."""
        if pmf is None:
            raise ValueError("the 'mi' planner needs the UAV's edge pmf")
        net = self.net
        mass = np.ascontiguousarray(pmf, dtype=np.float64)
        kappa = np.ascontiguousarray(kappa_mask, dtype=np.bool_)
        if mass.shape != (net.n_edges,) or kappa.shape != mass.shape:
            raise ValueError(f"pmf {mass.shape} and kappa_mask {kappa.shape} must both be ({net.n_edges},)")
        if not np.isfinite(mass).all():
            raise ValueError("the pmf holds a value that is not finite")
        target = self.target if c_opt is None else self.target_for(c_opt)
        return _pick(_best_paths(int(node), net.node_out_ptr, net.node_out, net.to_node, mass, kappa, target,
                                 self.collision_cost, self.horizon), self.rng)

    def plan(self, view: PlanView) -> np.ndarray:
        team = view.team
        pmf = view.pmf
        if team is not None and team.mode != "independent" and pmf is not None:
            pmf = self.team_masses(view, pmf)
        return self.path(view.node, pmf, view.kappa, view.c_opt)

    def team_masses(self, view: PlanView, pmf: np.ndarray) -> np.ndarray:
        """The edge masses this UAV plans on under team coordination (docs/method.md, "Team coordination"):
        ``sequential``: its team mates' planned edges (what is left of each received plan now) as looks that
        come back negative, the z = 0 update of eq. 3 with eq. 30-33 (β on the planned edges, 1 − α elsewhere, the
        sensor's rates at this UAV's height: the team's cameras are alike; renormalised); ``partition``: the
        masses outside its own cell times ``planner.partition_weight``."""
        team, ctx = view.team, self.ctx
        m = np.array(pmf, dtype=np.float64)
        if team.mode == "sequential":
            planned = np.zeros(len(m), dtype=bool)
            for plan in view.team_plans.values():
                edges, _ = plan.now(view.t, ctx.speed_mps, self.net)
                planned[edges] = True
            if planned.any():
                alpha, beta = (ctx.alpha, ctx.beta) if ctx.sensor is None else ctx.sensor.rates_at(float(view.xyz[2]))
                m *= np.where(planned, beta, 1.0 - alpha)
                tot = m.sum()
                if tot > 0:
                    m /= tot
        elif team.mode == "partition":
            m *= team.edge_weight
        return m
