"""UAVs: kinematics along planned paths, start positions, altitude-based collision avoidance.

Kinematics: first-order with speed saturation (the usual quadrotor approximation, paper §3.1): the
commanded velocity points at the path ahead and saturates at ``v_max``; with a fast inner loop this
is flight along the planned polylines at ``v_max``, which is what we integrate (exactly, including
corners: the distance left at an edge's end is carried onto the next edge).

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

import numpy as np

from .network import RoadNetwork

ALTITUDE_TAU_S = 1.0


def start_nodes(net: RoadNetwork, count: int) -> np.ndarray:
    """Start junctions for ``count`` UAVs (see the module docstring)."""
    x0, y0, x1, y1 = net.bbox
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

    @property
    def xy(self) -> np.ndarray:
        return self.xyz[:, :2]

    def set_path(self, i: int, edges) -> None:
        """Give UAV ``i`` a new path (edge indices starting at its current junction) and start it."""
        edges = [int(e) for e in edges]
        if not edges:
            raise ValueError(f"empty path for UAV {i}")
        if self.net.from_node[edges[0]] != self.node[i]:
            raise ValueError(f"path of UAV {i} does not start at its junction {self.node[i]}")
        self.paths[i] = edges
        self._begin_next(i)

    def _begin_next(self, i: int) -> None:
        e = self.paths[i].pop(0)
        self.edge[i] = e
        self.s[i] = 0.0
        self.node[i] = self.net.to_node[e]

    def step(self, dt: float) -> np.ndarray:
        """Fly ``dt`` seconds; returns the UAVs that reached the end of an edge and need a plan."""
        old = self.xyz[:, :2].copy()
        step = self.speed * dt
        need = np.zeros(self.U, dtype=bool)
        on_edge = self.edge >= 0
        if on_edge.any():
            idx = np.nonzero(on_edge)[0]
            s = self.s[idx] + step + self.carry[idx]
            self.carry[idx] = 0.0
            L = self.net.length[self.edge[idx]]
            # at an edge's end the UAV replans (paper: a new path at every junction)
            done = s >= L
            if done.any():
                di = idx[done]
                self.carry[di] = s[done] - L[done]
                s[done] = L[done]
                need[di] = True
            self.s[idx] = s
            self.xyz[idx, :2] = self.net.positions(self.edge[idx], s)
        off = ~on_edge
        if off.any():
            for i in np.nonzero(off)[0]:
                tgt = self.net.node_xy[self.node[i]]
                d = math.dist(self.xyz[i, :2], tgt)
                if d <= step:
                    self.xyz[i, :2] = tgt
                    need[i] = True
                else:
                    self.xyz[i, :2] += (tgt - self.xyz[i, :2]) * (step / d)
        moved = self.xyz[:, :2] - old
        dist = np.hypot(moved[:, 0], moved[:, 1])
        self.distance_m += dist
        turn = dist > 1e-9
        self.yaw[turn] = np.arctan2(moved[turn, 1], moved[turn, 0])
        self._altitude(dt)
        # a UAV at its junction with no edge yet (start) keeps asking for a plan
        need |= (self.edge < 0) & (np.hypot(*(self.xyz[:, :2] - self.net.node_xy[self.node]).T) < 1e-9)
        return np.nonzero(need)[0]

    def _altitude(self, dt: float) -> None:
        if self.U > 1 and self.r_c > 0:
            xy = self.xyz[:, :2]
            d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
            np.fill_diagonal(d, np.inf)
            self.avoiding = (d < self.r_c).any(axis=1)
        target = np.where(self.avoiding, self.avoid_alt, self.cruise)
        dz = np.clip((target - self.xyz[:, 2]) * (dt / ALTITUDE_TAU_S), -self.climb * dt, self.climb * dt)
        self.xyz[:, 2] += dz

    def planned_edges(self, i: int) -> list[int]:
        """The current edge and the rest of the plan of UAV ``i``."""
        cur = [int(self.edge[i])] if self.edge[i] >= 0 else []
        return cur + list(self.paths[i])
