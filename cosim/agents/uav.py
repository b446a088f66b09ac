"""UAVs: kinematics along planned paths, start positions, altitude-based collision avoidance.

Kinematics: first-order with speed saturation (the usual quadrotor approximation, paper §3.1): the
commanded velocity points at the path ahead and saturates at ``v_max``; with a fast inner loop this
is flight along the planned polylines at ``v_max``, which is what we integrate (exactly, including
corners: the distance left at an edge's end is carried onto the next edge). A plan may ask for less
(:meth:`UAVTeam.set_path` with a speed, a point to hold over, a time to decide again: what a UAV that
follows a car needs): the UAV then flies at that speed, hovers at the hold point (never past it), and asks
for a new decision when the time is up, also in the middle of an edge.

Collision avoidance (paper §4.2): the planner's κ_e keeps paths apart; in addition, when another UAV
is within the collision radius ``r_c`` (horizontal distance), a UAV climbs to its own avoidance
altitude ``altitude_m + (i + 1) · avoidance_step_m`` and returns to cruise altitude once clear.
Altitude follows a first-order lag (time constant 1 s) saturated at ``climb_rate_mps``.

Start positions (paper §5.1: opposite corners): above the junctions nearest to the bounding box's
corners, opposite corners first (SW, NE, NW, SE), then nearest to points spread evenly along the
perimeter; two UAVs never share a start junction (the next-nearest free one is taken). A scenario may
list positions instead; a UAV then flies straight to the nearest junction and joins the graph there.
"""

from __future__ import annotations

import math

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.world.network import RoadNetwork, lut_point

ALTITUDE_TAU_S = 1.0


@numba.njit(cache=True)
def fly(T, dt, net, r_c, cruise, climb, tau):  # pragma: no cover
    """One tick of every UAV's flight, in place; returns which UAVs need a plan (see UAVTeam.step). ``T`` is the
    team's state (:attr:`UAVTeam.arrays`: edge, s, carry, node, xyz, yaw, distance_m, avoiding, avoid_alt, and
    each UAV's plan: speed, hold point, time to its next decision)."""
    edge, s, carry, node, xyz, yaw, distance_m, avoiding, avoid_alt, speed, hold, replan_in, goal = T
    length, node_xy = net.length, net.node_xy
    U = edge.shape[0]
    need = np.zeros(U, dtype=np.bool_)
    for i in range(U):
        x0 = xyz[i, 0]
        y0 = xyz[i, 1]
        e = edge[i]
        step = speed[i] * dt
        if e >= 0:
            ss = s[i] + step + carry[i]
            carry[i] = 0.0
            h = hold[i]
            if h >= 0.0 and ss > h and h < length[e]:  # hover at the hold point: never past it, never back
                ss = max(s[i], h)
            elif ss >= length[e]:  # at an edge's end the UAV replans (a new path at every junction)
                carry[i] = ss - length[e]
                ss = length[e]
                need[i] = True
            s[i] = ss
            x, y = lut_point(net, e, ss)
        else:  # flying straight to its goal (its start junction, a junction or a point a plan named)
            tx = goal[i, 0]
            ty = goal[i, 1]
            d = math.hypot(tx - x0, ty - y0)
            if d <= step:
                x = tx
                y = ty
                if hold[i] < 0.0:  # at a junction: decide there (over a point: hover there)
                    need[i] = True
            else:
                x = x0 + (tx - x0) * (step / d)
                y = y0 + (ty - y0) * (step / d)
        dx = x - x0
        dy = y - y0
        moved = math.hypot(dx, dy)
        distance_m[i] += moved
        if moved > 1e-9:
            yaw[i] = math.atan2(dy, dx)
        xyz[i, 0] = x
        xyz[i, 1] = y
        if replan_in[i] < np.inf:  # a plan that asked to decide again after a time
            replan_in[i] -= dt
            if replan_in[i] <= 0.0:
                need[i] = True
    # altitude: climb to the avoidance altitude while another UAV is within r_c (first-order, saturated)
    for i in range(U):
        near = False
        if r_c > 0:
            for j in range(U):
                if j != i and math.hypot(xyz[i, 0] - xyz[j, 0], xyz[i, 1] - xyz[j, 1]) < r_c:
                    near = True
                    break
        avoiding[i] = near
        target = avoid_alt[i] if near else cruise
        dz = (target - xyz[i, 2]) * (dt / tau)
        lim = climb * dt
        xyz[i, 2] += min(max(dz, -lim), lim)
    return need


def start_nodes(net: RoadNetwork, count: int) -> np.ndarray:
    """Start junctions for ``count`` UAVs (see the module docstring), at the search area's corners."""
    x0, y0, x1, y1 = net.area_bbox
    corners = [(x0, y0), (x1, y1), (x0, y1), (x1, y0)]
    points = corners[:count]
    extra = count - len(points)
    if extra > 0:
        w, h = x1 - x0, y1 - y0
        per = 2 * (w + h)
        for k in range(extra):
            d = per * (k + 0.5) / extra
            if d < w:
                points.append((x0 + d, y0))
            elif d < w + h:
                points.append((x1, y0 + d - w))
            elif d < 2 * w + h:
                points.append((x1 - (d - w - h), y1))
            else:
                points.append((x0, y1 - (d - 2 * w - h)))
    has_out = np.diff(net.node_out_ptr) > 0
    used: set[int] = set()
    out = []
    for p in points:
        for v in net.nearest_nodes(np.asarray(p)):
            v = int(v)
            if has_out[v] and v not in used:
                used.add(v)
                out.append(v)
                break
        else:
            raise ValueError(f"not enough junctions for {count} UAVs")
    return np.asarray(out, dtype=np.int64)


class UAVTeam:
    """State of all UAVs (arrays over UAVs)."""

    def __init__(self, net: RoadNetwork, count: int, *, speed_mps: float, altitude_m: float,
                 collision_radius_m: float, avoidance_step_m: float = 3.0, climb_rate_mps: float = 3.0,
                 start_xy: np.ndarray | None = None):
        self.net = net
        self.U = int(count)
        self.speed = float(speed_mps)
        self.cruise = float(altitude_m)
        self.r_c = float(collision_radius_m)
        self.avoid_alt = self.cruise + (np.arange(self.U) + 1) * float(avoidance_step_m)
        self.climb = float(climb_rate_mps)
        if start_xy is None:
            nodes = start_nodes(net, self.U)
            xy = net.node_xy[nodes].copy()
        else:
            xy = np.asarray(start_xy, dtype=float).reshape(self.U, 2)
            has_out = np.diff(net.node_out_ptr) > 0
            nodes = np.array([next(int(v) for v in net.nearest_nodes(p) if has_out[v]) for p in xy])
        self.xyz = np.column_stack([xy, np.full(self.U, self.cruise)])
        self.yaw = np.zeros(self.U)
        self.node = nodes.astype(np.int64)  # junction at the end of the current leg
        self.edge = np.full(self.U, -1, dtype=np.int64)  # -1: flying straight to `node` (or hovering at it)
        self.s = np.zeros(self.U)
        self.carry = np.zeros(self.U)  # distance left over at the last junction
        self.paths: list[list[int]] = [[] for _ in range(self.U)]
        self.distance_m = np.zeros(self.U)
        self.avoiding = np.zeros(self.U, dtype=bool)
        #: each UAV's plan beyond its edges: its speed (m/s, at most the team's), the point it holds over on its
        #: current edge (m along it; -1: none), the time left to its next decision (s; inf: at its next junction)
        self.v = np.full(self.U, self.speed)
        self.hold = np.full(self.U, -1.0)
        self.replan_in = np.full(self.U, np.inf)
        #: where a UAV off the edges (edge -1) flies straight to: its start junction, a junction or a point
        self.goal = np.ascontiguousarray(net.node_xy[self.node], dtype=np.float64)
        #: the team's state as the flight kernel takes it (the same arrays)
        self.arrays = (self.edge, self.s, self.carry, self.node, self.xyz, self.yaw, self.distance_m, self.avoiding,
                       self.avoid_alt, self.v, self.hold, self.replan_in, self.goal)

    @property
    def xy(self) -> np.ndarray:
        return self.xyz[:, :2]

    def at_junction(self, i: int) -> bool:
        """UAV ``i`` is at the end of its edge, or off the edges at the junction it flew to (its start junction, or
        one a plan named): a decision there starts a new edge."""
        e = self.edge[i]
        if e < 0:
            g = self.net.node_xy[self.node[i]]
            return self.hold[i] < 0 and self.xyz[i, 0] == g[0] and self.xyz[i, 1] == g[1]
        return self.s[i] >= self.net.length[e]

    def set_path(self, i: int, edges, *, speed_mps: float | None = None, hold_s: float | None = None,
                 replan_s: float | None = None, fly_to: int | None = None, over=None, plan: bool = False) -> None:
        """Give UAV ``i`` a new path (edge indices starting at its current junction) and start it.

        With ``plan`` (a :class:`cosim.planning.base.Plan`), also: ``speed_mps`` (at most the team's speed; 0
        hovers), ``hold_s`` (hover at this many metres along the path's first edge; needs ``replan_s``), and
        ``replan_s`` (decide again after this long, also in the middle of an edge); and the path may start with
        the UAV's current edge (it goes on along it from where it is), or on a two-way street with that edge's
        reverse (it turns round), or at the junction ahead of it in the middle of an edge (it finishes the edge
        first); or, with no edges, it flies straight (over the roofs) to junction ``fly_to`` and decides there, or to
        the point ``over`` (x, y) and hovers over it (which needs ``replan_s``). A plain path keeps every default:
        full speed, a decision at the next junction."""
        net = self.net
        if plan and (fly_to is not None or over is not None):
            if len(np.asarray(edges)) or (fly_to is not None and over is not None):
                raise ValueError(f"plan of UAV {i}: fly_to or over comes alone, with no edges")
            if fly_to is not None:
                v = int(fly_to)
                if not 0 <= v < len(net.node_xy):
                    raise ValueError(f"plan of UAV {i}: fly_to must name a junction 0..{len(net.node_xy) - 1}, "
                                     f"got {fly_to!r}")
                goal, hover = net.node_xy[v], None
            else:
                goal = np.asarray(over, dtype=np.float64).reshape(2)
                if not np.isfinite(goal).all():
                    raise ValueError(f"plan of UAV {i}: over must be a point (x, y) in metres, got {over!r}")
                if replan_s is None:
                    raise ValueError(f"plan of UAV {i} hovers over a point but never decides again (give replan_s)")
                v, hover = net.nearest_node(goal), 0.0
            self.edge[i], self.node[i], self.s[i], self.carry[i] = -1, v, 0.0, 0.0
            self.goal[i] = goal
            self.paths[i] = []
            self._set_motion(i, speed_mps, hover, replan_s)
            return
        a = np.asarray(edges)
        if a.ndim != 1 or a.size == 0:
            raise ValueError(f"empty path for UAV {i}" if a.size == 0 else f"path of UAV {i} is not a list of edges")
        if a.dtype.kind not in "iu":  # (numpy's integer kinds: signed, unsigned)
            raise ValueError(f"path of UAV {i} names edges that are not integers: {a.tolist()}")
        path = a.tolist()  # (a plan is a few edges: Python's loop costs less than numpy's calls on them)
        if min(path) < 0 or max(path) >= net.n_edges:
            raise ValueError(f"path of UAV {i} names an edge outside 0..{net.n_edges - 1}: {path}")
        to_node, from_node = net.to_node, net.from_node
        for k in range(len(path) - 1):
            if to_node[path[k]] != from_node[path[k + 1]]:
                raise ValueError(f"path of UAV {i} is not a chain of edges: {path[k]} does not lead to {path[k + 1]}")
        if not plan:
            if net.from_node[path[0]] != self.node[i]:
                raise ValueError(f"path of UAV {i} does not start at its junction {self.node[i]}")
            if not self.at_junction(i):  # (a decision in the middle of an edge: the edge is finished first; off the
                self.paths[i] = path  # edges, the UAV flies to that junction first)
                if self.edge[i] < 0:
                    self.goal[i] = net.node_xy[self.node[i]]
            else:
                self.paths[i] = path
                self._begin_next(i)
            self.v[i], self.hold[i], self.replan_in[i] = self.speed, -1.0, np.inf
            return
        cur = int(self.edge[i])
        if hold_s is not None and replan_s is None:
            raise ValueError(f"plan of UAV {i} holds over a point but never decides again (give replan_s)")
        if cur >= 0 and path[0] == cur:  # on along the current edge, from where it is
            self.paths[i] = path[1:]
            self.carry[i] = 0.0
        elif cur >= 0 and path[0] == int(net.reverse_edge[cur]):  # turn round on a two-way street
            rev = path[0]
            self.s[i] = (net.length[cur] - self.s[i]) * (net.length[rev] / net.length[cur])
            self.edge[i], self.node[i], self.carry[i] = rev, net.to_node[rev], 0.0
            self.paths[i] = path[1:]
        elif net.from_node[path[0]] == self.node[i]:
            self.paths[i] = path
            if self.at_junction(i):
                self._begin_next(i)
            elif hold_s is not None:
                raise ValueError(f"plan of UAV {i} holds over a point of an edge it has not reached yet "
                                 f"({path[0]}; it is on {cur})")
        else:
            raise ValueError(f"path of UAV {i} does not start at its edge {cur}, its reverse or its junction "
                             f"{self.node[i]}")
        self._set_motion(i, speed_mps, hold_s, replan_s)

    def _set_motion(self, i: int, speed_mps, hold_s, replan_s) -> None:
        v = self.speed if speed_mps is None else float(speed_mps)
        if not (0.0 <= v and np.isfinite(v)):
            raise ValueError(f"plan of UAV {i}: speed {speed_mps!r} must be a speed >= 0 m/s")
        self.v[i] = min(v, self.speed)
        self.hold[i] = -1.0 if hold_s is None else max(float(hold_s), 0.0)
        if replan_s is not None and not (replan_s > 0 and np.isfinite(replan_s)):
            raise ValueError(f"plan of UAV {i}: replan_s {replan_s!r} must be a positive time in seconds")
        self.replan_in[i] = np.inf if replan_s is None else float(replan_s)

    def off_edges(self, i: int) -> bool:
        """UAV ``i`` flies off the road graph: to its start, or straight to a junction or point a plan named."""
        return self.edge[i] < 0

    def _begin_next(self, i: int) -> None:
        e = self.paths[i].pop(0)
        self.edge[i] = e
        self.s[i] = 0.0
        self.node[i] = self.net.to_node[e]

    def step(self, dt: float) -> np.ndarray:
        """Fly ``dt`` seconds; returns the UAVs that need a plan (at the end of an edge, or their plan's time up)."""
        need = fly(self.arrays, float(dt), self.net.arrays, self.r_c, self.cruise, self.climb, ALTITUDE_TAU_S)
        return np.nonzero(need)[0]

    def advance(self, n_ticks: int, dt: float) -> tuple[int, np.ndarray]:
        """Fly up to ``n_ticks`` ticks of ``dt`` seconds, stopping after the first tick at which a UAV
        reached the end of an edge; returns (ticks flown, the UAVs that need a plan). The same as
        calling :meth:`step` tick by tick, in one compiled call."""
        k, need = fly_until(int(n_ticks), self.arrays, float(dt), self.net.arrays, self.r_c, self.cruise, self.climb,
                            ALTITUDE_TAU_S)
        return int(k), np.nonzero(need)[0]

    def planned_edges(self, i: int) -> list[int]:
        """The current edge and the rest of the plan of UAV ``i``."""
        cur = [int(self.edge[i])] if self.edge[i] >= 0 else []
        return cur + list(self.paths[i])


@numba.njit(cache=True)
def fly_until(n_ticks, T, dt, net, r_c, cruise, climb, tau):  # pragma: no cover
    """Up to ``n_ticks`` ticks of :func:`fly`, stopping after the first tick at which a UAV needs a
    plan; returns (ticks flown, which UAVs need a plan)."""
    need = np.zeros(T[0].shape[0], dtype=np.bool_)
    for k in range(n_ticks):
        need = fly(T, dt, net, r_c, cruise, climb, tau)
        if need.any():
            return k + 1, need
    return n_ticks, need


def compile_kernels(net: RoadNetwork) -> None:
    """Compile (or load from numba's cache) the flight kernels on a one-UAV team over ``net``."""
    team = UAVTeam(net, 1, speed_mps=1.0, altitude_m=10.0, collision_radius_m=0.0)
    team.step(0.0)
    team.advance(1, 0.0)
