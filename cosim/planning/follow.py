"""The ``follow`` planner: search until the belief has the car, then hover over where it predicts the car and keep
it in view (docs/method.md, "Planners that track").

Per decision (at a junction, and every ``planner.follow_replan_s`` also in the middle of an edge or in the air):

1. **Where is the car?** The belief's mode edge ê (the edge of highest mass) and the point (x, y) at its particles'
   weighted mean distance along it; the belief's mass within ``planner.follow_radius_m`` of (x, y) (straight
   line); and those particles' weighted mean position ``planner.follow_horizon_s`` ahead, each moved along its
   edge at its speed (p_x, p_y). Particles on both directions of a street, which a camera cannot tell apart, pull
   that point to the street rather than along one direction.
2. **Has the belief got it?** The mass near (x, y) is at least ``planner.follow_mass`` (to go on following: half
   of it). If not, the UAV searches with ``planner.follow_search`` (``mi`` or ``eig``, their default settings)
   along the roads, deciding again every ``follow_replan_s`` so that it turns to follow as soon as its belief has
   the car; a UAV in the air after following first flies to the junction nearest it.
3. **Follow**: fly straight (over the roofs) to (p_x, p_y), at the speed that gets there by the next decision (at
   most ``agents.speed_mps``), and hover over it.
4. **Cover** (``planner.follow_cover = true``, a team mode for tracking): the UAV nearest to (x, y) among itself
   and the team mates it knows of follows; the others, in id order, hover over the car's likely next junctions:
   the end of ê, then the ends of ê's successors in order of their mass.

The filters' speed model decides how well step 1 predicts the car: with ``filter.speed = "street"`` the particles
drive near the street's speed, as the car does (docs/results.md, the track study).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.planning.base import Plan, Planner, PlannerContext, PlanView
from cosim.world.network import RoadNetwork, lut_point

SEARCHERS = ("mi", "eig")
NO_EDGES = np.zeros(0, dtype=np.int64)


@numba.njit(cache=True)
def _locate(net, pmf, edge, s, v, w, r, rt, horizon):  # pragma: no cover
    """:meth:`FollowPlanner.locate` in one pass over the particles (``net``: the network's
    :class:`~cosim.world.network.NetArrays`): ``(mass, x, y, px, py, ê)``."""
    e = 0
    top = -np.inf
    for b in range(pmf.shape[0]):  # (the first of equal maxima, as numpy's argmax)
        if pmf[b] > top:
            top = pmf[b]
            e = b
    tot, ws = 0.0, 0.0
    for k in range(edge.shape[0]):
        if edge[k] == e:
            tot += w[k]
            ws += w[k] * s[k]
    s0 = ws / tot if tot > 0 else net.length[e] / 2
    x, y = lut_point(net, e, s0)
    bbox, r2, rt2 = net.bbox, r * r, rt * rt
    any_near = False
    wn = wc = 0.0  # the weights near (the mass) and close, and their later positions' weighted sums
    nx = ny = cx = cy = 0.0
    for k in range(edge.shape[0]):
        ek = edge[k]
        gx = max(bbox[ek, 0] - x, 0.0, x - bbox[ek, 2])
        gy = max(bbox[ek, 1] - y, 0.0, y - bbox[ek, 3])
        if gx * gx + gy * gy > r2:
            continue
        any_near = True
        qx, qy = lut_point(net, ek, s[k])
        d2 = (qx - x) * (qx - x) + (qy - y) * (qy - y)
        if d2 > r2:
            continue
        wk = w[k]
        lx, ly = lut_point(net, ek, min(s[k] + v[k] * horizon, net.length[ek]))
        wn += wk
        nx += wk * lx
        ny += wk * ly
        if d2 <= rt2:
            wc += wk
            cx += wk * lx
            cy += wk * ly
    if not any_near or wn <= 0:
        return 0.0, x, y, x, y, e
    if not (wc > 0):  # (none close, or only particles a fusion left without weight): every particle near
        return wn, x, y, nx / wn, ny / wn, e
    return wn, x, y, cx / wc, cy / wc, e


def compile_kernels(net: RoadNetwork) -> None:
    """Compile (or load from numba's cache) the follow planner's kernel on tiny inputs."""
    from cosim.common.arrays import readonly

    z = readonly(np.zeros(1))  # (the views a planner sees are read-only, a type of their own to numba)
    _locate(net.arrays, readonly(np.ones(net.n_edges)), readonly(np.zeros(1, dtype=np.int32)), z, z,
            readonly(np.ones(1)), 1.0, 1.0, 1.0)


_compiled = False


class FollowPlanner(Planner):
    """Search, then follow the car the belief has found (module docstring)."""

    uses_belief = True

    @dataclass(frozen=True)
    class Settings:
        """``[planner]`` keys of the follow planner."""

        follow_search: str = "mi"  #: the planner that searches until the belief has the car: "mi" | "eig"
        follow_horizon_s: float = 1.0  #: fly to where the belief predicts the car this long ahead, s
        follow_replan_s: float = 0.5  #: decide again this often, also in the middle of an edge, s
        follow_radius_m: float = 40.0  #: the belief has the car: this much mass within this distance of its estimate
        follow_mass: float = 0.5
        follow_target_m: float = 15.0  #: look at the particles within this distance of the estimate, m
        follow_cover: bool = False  #: one UAV follows, the others cover the car's likely next junctions

        def problems(self):
            if self.follow_search not in SEARCHERS:
                yield "follow_search", f"must be one of {', '.join(SEARCHERS)}; got {self.follow_search!r}"
            for k in ("follow_horizon_s", "follow_replan_s", "follow_radius_m", "follow_target_m"):
                v = getattr(self, k)
                if not (v > 0 and math.isfinite(v)):
                    yield k, f"must be positive, got {v!r}"
            if not 0.0 < self.follow_mass <= 1.0:
                yield "follow_mass", f"must be in (0, 1], got {self.follow_mass!r}"

    def __init__(self, ctx: PlannerContext):
        super().__init__(ctx)
        st = ctx.settings if ctx.settings is not None else self.Settings()
        self.st = st
        self.horizon = float(st.follow_horizon_s)
        self.replan = float(st.follow_replan_s)
        self.speed = float(ctx.speed_mps)
        from cosim.planning.eig import EIGPlanner
        from cosim.planning.mi import MIPlanner

        sub = dataclasses.replace(ctx, settings=None)  # (the searcher's own defaults; the same stream)
        self.searcher = (MIPlanner if st.follow_search == "mi" else EIGPlanner)(sub)
        self._search_rest: list[int] = []  #: the rest of the last search path (to go on with mid-edge)
        self.following = False  #: the last decision followed the car (else it searched)
        global _compiled
        if not _compiled:  # the first follow planner of a process pays the compilation as set-up, not loop time
            compile_kernels(self.net)
            _compiled = True

    # ------------------------------------------------------------------ the estimate
    def locate(self, view: PlanView) -> tuple[float, float, float, float, float, int]:
        """Where the belief puts the car: (mass, x, y, px, py, ê). ê is the mode edge and (x, y) the point at its
        particles' weighted mean distance along it; ``mass`` is the belief's weight within ``follow_radius_m``
        of (x, y) (straight line), and (px, py) those particles' weighted mean position ``follow_horizon_s``
        ahead, each moved along its edge at its speed (so particles on both directions of a street, which a
        camera cannot tell apart, pull the prediction to the street, not along one of its directions)."""
        part, st = view.particles, self.st
        mass, x, y, px, py, e = _locate(self.net.arrays, np.ascontiguousarray(view.pmf, dtype=np.float64),
                                        part.edge, part.s, part.v, part.w, float(st.follow_radius_m),
                                        float(st.follow_target_m), self.horizon)
        return float(mass), float(x), float(y), float(px), float(py), int(e)

    # -------------------------------------------------------------------- the plan
    def plan(self, view: PlanView):
        pmf = view.pmf
        if pmf is None or view.particles is None:
            raise ValueError("the 'follow' planner needs the UAV's belief")
        mass, x, y, px, py, e_hat = self.locate(view)
        # start following when the belief has the car; go on while it keeps half that mass near its estimate
        keep = self.st.follow_mass * (0.5 if self.following else 1.0)
        if mass < keep:
            self.following = False
            return self.search(view)
        self.following = True
        if self.st.follow_cover:
            goal = self.cover_goal(view, self.car_route(pmf, e_hat), x, y, pmf)
            if goal is not None:  # a team mate follows: wait over the car's next junction
                return Plan(NO_EDGES, over=tuple(self.net.node_xy[goal]), replan_s=self.replan)
        d = math.hypot(px - float(view.xyz[0]), py - float(view.xyz[1]))  # (there by the next decision)
        return Plan(NO_EDGES, over=(px, py), speed_mps=min(self.speed, d / self.replan),
                    replan_s=self.replan)

    def search(self, view: PlanView):
        """A search decision: the searcher's path at a junction; in the middle of an edge, on along the last one;
        off the edges (after following), first to the nearest junction."""
        if view.edge < 0 and not view.at_junction:
            return Plan(NO_EDGES, fly_to=int(view.node), replan_s=self.replan)
        if view.at_junction:
            path = np.asarray(self.searcher.plan(view), dtype=np.int64)
            self._search_rest = path[1:].tolist()
            return Plan(path, replan_s=self.replan)
        rest, net = self._search_rest, self.net
        if rest and int(net.from_node[rest[0]]) != int(net.to_node[view.edge]):
            rest = []  # (the last search path was not along this edge)
        return Plan(np.array([view.edge] + rest, dtype=np.int64), replan_s=self.replan)

    def car_route(self, pmf: np.ndarray, e: int, n: int = 4) -> list[int]:
        """The car's likely way on: its edge, then at each junction the successor of highest mass (up to ``n``
        edges, never one twice)."""
        net = self.net
        route = [int(e)]
        while len(route) < n:
            nxt = net.successors(route[-1])
            if len(nxt) == 0:
                break
            e = int(nxt[int(np.argmax(pmf[nxt]))])
            if e in route:
                break
            route.append(e)
        return route

    def cover_goal(self, view: PlanView, route: list[int], x: float, y: float, pmf: np.ndarray) -> int | None:
        """Under ``follow_cover``: the junction this UAV covers, or None if it is the one that follows (the
        nearest to the estimate among itself and the team mates it knows of; ties to the lower id)."""
        team = [int(view.uav)] + [int(j) for j in np.flatnonzero(view.known)]
        xyz = view.team_xyz
        d = {j: math.hypot(float(xyz[j, 0]) - x, float(xyz[j, 1]) - y) for j in team}
        follower = min(team, key=lambda j: (d[j], j))
        if follower == view.uav:
            return None
        rank = sorted(j for j in team if j != follower).index(int(view.uav))
        net = self.net
        e_car = route[0]
        goals = [int(net.to_node[e_car])]
        nxt = net.successors(e_car)
        for k in np.argsort(-pmf[nxt], kind="stable"):
            g = int(net.to_node[int(nxt[k])])
            if g not in goals:
                goals.append(g)
        return goals[min(rank, len(goals) - 1)]
