"""The paper's naive baseline, in its two readings: UAVs that move "randomly", with no filter and no fusion.

The paper describes its baseline in one sentence as UAVs moving "randomly" with no filter and no
fusion. It has two readings, both provided (``uses_belief = False``: the engine runs no filter):

* ``"random"`` (:class:`RandomWalkPlanner`) — a random walk: at every edge end a uniformly random
  out-edge of the junction (edges flagged by the collision mask are avoided when an unflagged one
  exists; that is the only use of the mask). ``plan`` returns one edge.
* ``"random_goal"`` (:class:`RandomGoalPlanner`) — random waypoints: a uniformly random goal edge,
  reached by the shortest junction path (by length) and then the goal edge itself; on arrival a new
  goal is drawn. ``plan`` returns the remaining edges of the current route; the route is planner
  state, so use one planner object per UAV. The collision mask is ignored (no information is used).
"""

from __future__ import annotations

import numpy as np

from cosim.planning.base import Planner, PlannerContext, PlanView


class RandomWalkPlanner(Planner):
    """Naive baseline, random-walk reading: a uniformly random out-edge at every edge end.

    Out-edges flagged in ``kappa_mask`` are avoided when an unflagged one exists (collision
    avoidance only); the belief is ignored. Returns one edge.
    """

    uses_belief = False

    def path(self, node: int, kappa_mask: np.ndarray) -> np.ndarray:
        """One random out-edge of junction ``node`` (avoiding ``kappa_mask`` where possible)."""
        out = self.net.out_edges(int(node))
        if len(out) == 0:
            return np.empty(0, dtype=np.int32)
        free = out[~np.asarray(kappa_mask, dtype=bool)[out]]
        choices = free if len(free) else out
        return np.asarray([choices[int(self.rng.integers(len(choices)))]], dtype=np.int32)

    def plan(self, view: PlanView) -> np.ndarray:
        return self.path(view.node, view.kappa)


class RandomGoalPlanner(Planner):
    """Naive baseline, random-waypoint reading: shortest route to a uniformly random goal edge.

    The route is the shortest junction path (by length, scipy Dijkstra from the current junction)
    to the goal's from-junction, then the goal edge itself. ``plan`` returns the remaining edges
    of the route. Call it after the UAV has flown at least one of the returned edges (at every
    edge end, or at the end of the returned route), with the junction reached: the planner finds
    that junction on the route after the previous position, earliest first (a route may pass a
    junction twice when the goal edge leads back onto it). At the route's end, or off the route,
    a new goal is drawn.
    The belief and the collision mask are ignored. Keep one object per UAV.
    """

    uses_belief = False

    def __init__(self, ctx: PlannerContext):
        from scipy.sparse import csr_matrix

        super().__init__(ctx)
        net = self.net
        n = net.n_nodes
        # shortest parallel edge per junction pair; lengths clamped > 0 (csgraph drops zeros)
        order = np.argsort(-net.length, kind="stable")
        pair_edge: dict[tuple[int, int], int] = {}
        for e in order.tolist():
            pair_edge[(int(net.from_node[e]), int(net.to_node[e]))] = e
        self._pair_edge = pair_edge
        rows = np.fromiter((u for u, _ in pair_edge), dtype=np.int64, count=len(pair_edge))
        cols = np.fromiter((v for _, v in pair_edge), dtype=np.int64, count=len(pair_edge))
        w = np.maximum(net.length[np.fromiter(pair_edge.values(), dtype=np.int64, count=len(pair_edge))], 1e-9)
        self._graph = csr_matrix((w, (rows, cols)), shape=(n, n))
        self.route: list[int] = []
        self.goal: int | None = None
        self._k = 0  # index of the UAV's current junction in the route's vertex sequence

    def _new_route(self, node: int) -> None:
        from scipy.sparse.csgraph import dijkstra

        dist, pred = dijkstra(self._graph, directed=True, indices=node, return_predecessors=True)
        reachable = np.isfinite(dist[self.net.from_node])
        if not reachable.any():
            self.route, self.goal, self._k = [], None, 0
            return
        cand = np.flatnonzero(reachable)  # uniform over goal edges the UAV can reach
        goal = int(cand[int(self.rng.integers(len(cand)))])
        path_nodes = [int(self.net.from_node[goal])]
        while path_nodes[-1] != node:
            path_nodes.append(int(pred[path_nodes[-1]]))
        path_nodes.reverse()
        route = [self._pair_edge[(a, b)] for a, b in zip(path_nodes[:-1], path_nodes[1:])]
        route.append(goal)
        self.route, self.goal, self._k = route, goal, 0

    def plan(self, view: PlanView) -> np.ndarray:
        return self.path(view.node)

    def path(self, node: int) -> np.ndarray:
        """The rest of the route from junction ``node`` (a new goal at the route's end or off it)."""
        node = int(node)
        if self.route:
            verts = [int(self.net.from_node[self.route[0]])] + [int(self.net.to_node[e]) for e in self.route]
            # the UAV flew >= 1 edge since the last call: its junction is later on the route
            j = next((i for i in range(self._k + 1, len(self.route)) if verts[i] == node), None)
            if j is None:  # arrived (end of route) or off the route
                self._new_route(node)
            else:
                self._k = j
        else:
            self._new_route(node)
        return np.asarray(self.route[self._k:], dtype=np.int32)
