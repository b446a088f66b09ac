"""Tests of cosim.planner: C_opt (eq. 35–36), edge costs (eq. 37–38), exact P-edge paths (eq. 39),
and the random baselines."""

from __future__ import annotations

import math
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from cosim.world.network import RoadNetwork
from cosim.common.errors import UserError
from cosim.planning import (
    RandomGoalPlanner,
    best_path,
    binary_mi,
    c_opt,
    edge_costs,
    make_planner,
)


# ----------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def grid(tmp_path_factory):
    """The built-in 5x5 lab grid, generated into a fresh cache folder."""
    old = os.environ.get("COSIM_CACHE")
    os.environ["COSIM_CACHE"] = str(tmp_path_factory.mktemp("cosim_cache"))
    try:
        from cosim.world.cache import resolve_network
        from cosim.world.network import load_network

        net = load_network(resolve_network("lab_grid"))
    finally:
        if old is None:
            os.environ.pop("COSIM_CACHE", None)
        else:
            os.environ["COSIM_CACHE"] = old
    return net


def make_net(n_nodes: int, arcs: list[tuple[int, int]], lengths: list[float] | None = None,
             node_xy: np.ndarray | None = None, turns: bool = False) -> RoadNetwork:
    """A hand-made RoadNetwork: junctions on a circle (or at ``node_xy``), straight edges; no turn successors,
    or with ``turns`` every out-edge of an edge's end junction."""
    if node_xy is None:
        ang = 2 * np.pi * np.arange(n_nodes) / n_nodes
        node_xy = np.c_[100 * np.cos(ang), 100 * np.sin(ang)]
    frm = np.array([a for a, _ in arcs], dtype=np.int32)
    to = np.array([b for _, b in arcs], dtype=np.int32)
    shapes = []
    for a, b in arcs:
        p, q = node_xy[a], node_xy[b]
        if a == b:  # self-loop: a little triangle
            shapes.append(np.array([p, p + [5.0, 0.0], p + [0.0, 5.0], p]))
        else:
            shapes.append(np.array([p, q]))
    shape_ptr = np.zeros(len(arcs) + 1, dtype=np.int64)
    shape_ptr[1:] = np.cumsum([len(s) for s in shapes])
    cums = [np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(s, axis=0).T))]) for s in shapes]
    length = np.array(lengths, dtype=float) if lengths is not None else np.array([c[-1] for c in cums])
    out_lists = [[] for _ in range(n_nodes)]
    for i, a in enumerate(frm):
        out_lists[a].append(i)
    node_out_ptr = np.zeros(n_nodes + 1, dtype=np.int64)
    node_out_ptr[1:] = np.cumsum([len(x) for x in out_lists])
    node_out = np.array([e for x in out_lists for e in x], dtype=np.int32)
    succ_lists = [out_lists[b] if turns else [] for _, b in arcs]
    succ_ptr = np.zeros(len(arcs) + 1, dtype=np.int64)
    succ_ptr[1:] = np.cumsum([len(x) for x in succ_lists])
    succ = np.array([e for x in succ_lists for e in x], dtype=np.int32)
    return RoadNetwork(
        path=Path("hand.net.xml"), edge_ids=[f"e{i}" for i in range(len(arcs))], from_node=frm, to_node=to,
        length=length, speed_limit=np.full(len(arcs), 10.0), shape_ptr=shape_ptr, shape_xy=np.vstack(shapes),
        shape_cum=np.concatenate(cums), succ_ptr=succ_ptr, succ=succ, node_ids=[f"n{i}" for i in range(n_nodes)], node_xy=node_xy,
        node_out_ptr=node_out_ptr, node_out=node_out)


def random_strong_net(seed: int) -> RoadNetwork:
    """A random strongly connected digraph: a Hamiltonian cycle plus random extra arcs
    (with parallel arcs, 2-cycles and the odd self-loop)."""
    r = np.random.default_rng(seed)
    n = int(r.integers(4, 9))
    perm = r.permutation(n)
    arcs = [(int(perm[i]), int(perm[(i + 1) % n])) for i in range(n)]
    for _ in range(int(r.integers(n, 3 * n))):
        a, b = r.integers(n, size=2)
        if a != b or r.random() < 0.2:
            arcs.append((int(a), int(b)))
    return make_net(n, arcs)


# ------------------------------------------------------------------------- brute force, plainly
def is_chain(net: RoadNetwork, start: int, path) -> bool:
    prev = start
    for e in path:
        if net.from_node[e] != prev:
            return False
        prev = net.to_node[e]
    return True


def is_path(net: RoadNetwork, start: int, path) -> bool:
    """Paper §4: all vertices distinct except that the last may equal the first."""
    if not is_chain(net, start, path):
        return False
    verts = [start] + [int(net.to_node[e]) for e in path]
    if len(set(verts[:-1])) != len(verts) - 1:
        return False
    return verts[-1] not in verts[1:-1]


def all_chains(net: RoadNetwork, start: int, k: int):
    """Every chain of exactly k edges from start (no vertex checks at all)."""
    if k == 0:
        yield ()
        return
    for e in range(net.n_edges):
        if net.from_node[e] == start:
            for rest in all_chains(net, int(net.to_node[e]), k - 1):
                yield (e,) + rest


def brute_best(net: RoadNetwork, start: int, costs: np.ndarray, horizon: int):
    """(length, min cost, set of optimal paths) over the longest paths with <= horizon edges."""
    for k in range(horizon, 0, -1):
        paths = [p for p in all_chains(net, start, k) if is_path(net, start, p)]
        if paths:
            cost = {p: float(sum(costs[e] for e in p)) for p in paths}
            best = min(cost.values())
            return k, best, {p for p, c in cost.items() if abs(c - best) <= 1e-9 * max(best, 1e-300)}
    return 0, 0.0, {()}


# ------------------------------------------------------------------------------------- eq. 35–36
def c_opt_by_formula(a: float, b: float) -> float:
    gamma = ((a ** a * (1 - a) ** (1 - a)) / (b ** b * (1 - b) ** (1 - b))) ** (1 / (1 - a - b))
    return (1 - a * (gamma + 1)) / ((1 - a - b) * (gamma + 1))


def mi_by_joint(c: float, a: float, b: float) -> float:
    """I(x; z) from the joint table of eq. 30–33."""
    px = {1: c, 0: 1 - c}
    pz_x = {(1, 1): 1 - b, (0, 1): b, (1, 0): a, (0, 0): 1 - a}  # (z, x)
    pz = {z: sum(pz_x[(z, x)] * px[x] for x in (0, 1)) for z in (0, 1)}
    out = 0.0
    for x in (0, 1):
        for z in (0, 1):
            j = px[x] * pz_x[(z, x)]
            if j > 0:
                out += j * math.log(j / (px[x] * pz[z]))
    return out


RATES = [(0.01, 0.05), (0.05, 0.01), (0.1, 0.1), (0.0, 0.2), (0.2, 0.0), (0.3, 0.25), (0.001, 0.4)]


def test_c_opt_value_from_paper_rates():
    assert c_opt(0.01, 0.05) == pytest.approx(0.481, abs=5e-4)
    assert c_opt(0.1, 0.1) == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("a,b", [r for r in RATES if r[0] > 0 and r[1] > 0])
def test_c_opt_matches_eq_35_36(a, b):
    assert c_opt(a, b) == pytest.approx(c_opt_by_formula(a, b), rel=1e-12)


@pytest.mark.parametrize("a,b", RATES)
def test_c_opt_maximises_binary_mi(a, b):
    for c in (0.0, 0.1, 0.37, 0.5, 0.9):
        assert binary_mi(c, a, b) == pytest.approx(mi_by_joint(c, a, b), abs=1e-12)
    grid_c = np.linspace(0.0, 1.0, 200001)
    mi = binary_mi(grid_c, a, b)
    c_scan = grid_c[np.argmax(mi)]
    copt = c_opt(a, b)
    assert abs(c_scan - copt) < 2e-5
    assert binary_mi(copt, a, b) >= mi.max() - 1e-12


@pytest.mark.parametrize("a,b", [(0.5, 0.5), (0.6, 0.45), (-0.1, 0.1), (0.1, 1.0), (1.0, 0.0), (float("nan"), 0.1)])
def test_c_opt_rejects_bad_rates(a, b):
    with pytest.raises(ValueError):
        c_opt(a, b)


# ------------------------------------------------------------------------------------- eq. 37–38
def test_edge_costs_eq_37_38():
    mass = np.array([0.5, 0.2, 0.3, 0.0])
    kappa = np.array([False, True, False, True])
    got = edge_costs(mass, 0.4, kappa, 10.0)
    np.testing.assert_allclose(got, [0.1, 10.2, 0.1, 10.4])
    with pytest.raises(ValueError):
        edge_costs(mass, 0.4, kappa[:3], 10.0)


# ---------------------------------------------------------------------------------------- eq. 39
HAND_ARCS = [(0, 1), (1, 2), (2, 0), (0, 3), (3, 2), (2, 4), (4, 0), (1, 0), (3, 4), (4, 3), (1, 4), (0, 1)]


@pytest.mark.parametrize("horizon", [1, 2, 3, 4, 5])
def test_best_path_hand_graph_matches_brute_force(horizon):
    net = make_net(5, HAND_ARCS)
    costs = np.array([0.3, 0.1, 0.5, 0.2, 0.2, 0.05, 0.4, 0.0, 0.6, 0.1, 0.35, 0.25])
    for start in range(net.n_nodes):
        path = best_path(net, start, costs, horizon, np.random.default_rng(0))
        k, best, optimal = brute_best(net, start, costs, horizon)
        assert path.dtype == np.int32
        assert len(path) == k
        assert is_path(net, start, path.tolist())
        assert float(costs[path].sum()) == pytest.approx(best, rel=1e-12, abs=1e-15)
        assert tuple(path.tolist()) in optimal


def test_best_path_hand_graph_known_answer():
    # from 0 with P=2: 0->1->0 via the cheap back edge 7 (a closed path, allowed at the end)
    net = make_net(5, HAND_ARCS)
    costs = np.array([0.3, 0.1, 0.5, 0.2, 0.2, 0.05, 0.4, 0.0, 0.6, 0.1, 0.35, 0.25])
    assert best_path(net, 0, costs, 2, np.random.default_rng(0)).tolist() == [11, 7]
    # P=3 may not return to 0 in the middle: best is 0 -3-> 3 -4-> 2 -5-> 4 (0.45) ...
    # ... vs 0 -11-> 1 -1-> 2 -5-> 4 (0.40) and 0 -11-> 1 -10-> 4 -9-> 3 (0.70)
    assert best_path(net, 0, costs, 3, np.random.default_rng(0)).tolist() == [11, 1, 5]


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("horizon", [1, 2, 3, 4, 5])
def test_best_path_random_strong_graphs_match_brute_force(seed, horizon):
    net = random_strong_net(seed)
    r = np.random.default_rng(1000 + seed)
    costs = r.random(net.n_edges)
    costs[r.random(net.n_edges) < 0.3] = 0.25  # some equal costs so ties occur
    for start in range(net.n_nodes):
        path = best_path(net, start, costs, horizon, np.random.default_rng(seed))
        k, best, optimal = brute_best(net, start, costs, horizon)
        assert len(path) == k
        assert is_path(net, start, path.tolist())
        assert float(costs[path].sum()) == pytest.approx(best, rel=1e-12, abs=1e-15)
        assert tuple(path.tolist()) in optimal


def test_best_path_shorter_when_no_full_path_exists():
    # 0 -> 1 -> 2 (dead end) and 0 -> 3 (dead end): longest path has 2 edges
    net = make_net(4, [(0, 1), (1, 2), (0, 3)])
    costs = np.array([0.9, 0.9, 0.0])  # the short branch is cheaper but shorter
    for horizon in (2, 3, 5):
        path = best_path(net, 0, costs, horizon, np.random.default_rng(0))
        assert path.tolist() == [0, 1]
    assert best_path(net, 0, costs, 1, np.random.default_rng(0)).tolist() == [2]
    assert best_path(net, 2, costs, 3, np.random.default_rng(0)).tolist() == []
    # a triangle with a tail: from 0 no 4-edge path exists (only 3 other vertices reachable once)
    net = make_net(4, [(0, 1), (1, 2), (2, 0), (1, 3), (3, 2), (2, 1)])
    costs = np.array([0.1, 0.7, 0.1, 0.2, 0.3, 0.05])
    path = best_path(net, 0, costs, 5, np.random.default_rng(0))
    k, best, optimal = brute_best(net, 0, costs, 5)
    assert len(path) == k < 5
    assert tuple(path.tolist()) in optimal
    assert is_path(net, 0, path.tolist())


@pytest.mark.parametrize("horizon", [1, 2, 3, 4])
def test_best_path_lab_grid_matches_brute_force(grid, horizon):
    r = np.random.default_rng(7)
    mass = r.dirichlet(np.full(grid.n_edges, 0.3))
    costs = edge_costs(mass, c_opt(0.01, 0.05) / horizon, np.zeros(grid.n_edges, bool), 10.0)
    for start in r.choice(grid.n_nodes, size=6, replace=False):
        path = best_path(grid, int(start), costs, horizon, np.random.default_rng(0))
        k, best, optimal = brute_best(grid, int(start), costs, horizon)
        assert len(path) == k == horizon
        assert tuple(path.tolist()) in optimal


def test_best_path_rejects_bad_input(grid):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        best_path(grid, 0, np.zeros(grid.n_edges), 0, rng)
    with pytest.raises(ValueError):
        best_path(grid, 0, -np.ones(grid.n_edges), 2, rng)
    with pytest.raises(ValueError):
        best_path(grid, 0, np.zeros(grid.n_edges + 1), 2, rng)


def interior_node(net: RoadNetwork) -> int:
    deg = np.diff(net.node_out_ptr)
    return int(np.flatnonzero(deg == deg.max())[0])


def test_kappa_diverts_path_from_other_uav(grid):
    start = interior_node(grid)
    r = np.random.default_rng(3)
    pmf = r.dirichlet(np.ones(grid.n_edges))
    # make one first edge clearly the most informative
    first = int(grid.out_edges(start)[0])
    pmf[first] += 1.0
    pmf /= pmf.sum()
    none = np.zeros(grid.n_edges, dtype=bool)
    planner = make_planner("mi", grid, alpha=0.01, beta=0.05, horizon_edges=3, rng=np.random.default_rng(0))
    free_path = planner.path(start, pmf, none)
    assert free_path[0] == first
    # another UAV hovers over the middle of that edge
    other = grid.positions(np.array([free_path[0]]), np.array([grid.length[free_path[0]] / 2]))
    kappa = grid.edges_near(other, 5.0)
    assert kappa[free_path[0]]
    path = planner.path(start, pmf, kappa)
    assert not kappa[path].any()
    assert path[0] != first
    assert is_path(grid, start, path.tolist())
    k, best, optimal = brute_best(grid, start, planner.costs(pmf, kappa), 3)
    assert tuple(path.tolist()) in optimal


def test_default_collision_cost_dominates_information_cost():
    """With the default c (scenario and make_planner), a 5-edge path with one flagged edge and perfect
    information (every mass at C_opt) loses to a κ-free path with the worst (every mass 0: I_e = C_opt,
    the largest I_e of a zero edge); a c below 5 C_opt would not keep the UAVs apart."""
    from cosim.planning.mi import MIPlanner

    C = c_opt(0.01, 0.05)
    # two 5-edge chains from junction 0 back to it: A = edges 0-4, B = edges 5-9
    arcs = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 0), (0, 5), (5, 6), (6, 7), (7, 8), (8, 0)]
    net = make_net(9, arcs)
    pmf = np.r_[np.full(5, C), np.zeros(5)]
    kappa = np.zeros(net.n_edges, dtype=bool)
    kappa[2] = True
    default = make_planner("mi", net, alpha=0.01, beta=0.05, rng=np.random.default_rng(0), horizon_edges=5)
    assert default.collision_cost == MIPlanner.Settings().collision_cost == 10.0
    assert default.path(0, pmf, kappa).tolist() == [5, 6, 7, 8, 9]
    weak = make_planner("mi", net, alpha=0.01, beta=0.05, rng=np.random.default_rng(0), horizon_edges=5,
                        collision_cost=0.9 * 5 * C)
    assert weak.path(0, pmf, kappa).tolist() == [0, 1, 2, 3, 4]


def test_edge_target_path_uses_c_opt_over_p():
    # two 2-edge paths from 0: A = 0->1->2 with masses C/2, C/2; B = 0->3->4 with masses C, 0.02
    net = make_net(6, [(0, 1), (1, 2), (0, 3), (3, 4), (2, 5), (4, 5), (5, 0)])
    C = c_opt(0.01, 0.05)
    pmf = np.array([C / 2, C / 2, C, 0.02, 0.0, 0.0, 0.0])
    pmf[-1] = 1.0 - pmf.sum()
    kappa = np.zeros(net.n_edges, dtype=bool)
    p_edge = make_planner("mi", net, alpha=0.01, beta=0.05, horizon_edges=2, edge_target="edge", rng=np.random.default_rng(0))
    p_path = make_planner("mi", net, alpha=0.01, beta=0.05, horizon_edges=2, edge_target="path", rng=np.random.default_rng(0))
    assert p_edge.target == pytest.approx(C)
    assert p_path.target == pytest.approx(C / 2)
    assert p_edge.path(0, pmf, kappa).tolist() == [2, 3]  # eq. 37 as printed: one edge at C_opt
    assert p_path.path(0, pmf, kappa).tolist() == [0, 1]  # C_opt spread over the path
    p5 = make_planner("mi", net, alpha=0.01, beta=0.05, horizon_edges=5, edge_target="path",
                      rng=np.random.default_rng(0))
    assert p5.target == pytest.approx(C / 5)


def test_tie_breaking_reproducible_and_uniform(grid):
    start = interior_node(grid)
    pmf = np.full(grid.n_edges, 1.0 / grid.n_edges)  # every edge costs the same: all paths tie
    kappa = np.zeros(grid.n_edges, dtype=bool)

    def draws(seed, n):
        p = make_planner("mi", grid, alpha=0.01, beta=0.05, horizon_edges=3, rng=np.random.default_rng(seed))
        return [tuple(p.path(start, pmf, kappa).tolist()) for _ in range(n)]

    assert draws(11, 30) == draws(11, 30)
    assert draws(11, 30) != draws(12, 30)
    k, _, optimal = brute_best(grid, start, np.full(grid.n_edges, 1.0), 3)
    assert len(optimal) > 10
    got = Counter(draws(5, 60 * len(optimal)))
    assert set(got) == optimal
    counts = np.array([got[p] for p in sorted(optimal)])
    assert stats.chisquare(counts).pvalue > 1e-3


# ------------------------------------------------------------------------------------ baselines
def test_random_planner_uniform_out_edge(grid):
    start = interior_node(grid)
    out = grid.out_edges(start).tolist()
    assert len(out) >= 3
    p = make_planner("random", grid, alpha=0.01, beta=0.05, rng=np.random.default_rng(42))
    none = np.zeros(grid.n_edges, dtype=bool)
    picks = [p.path(start, none) for _ in range(4000)]
    assert all(len(x) == 1 and x.dtype == np.int32 for x in picks)
    got = Counter(int(x[0]) for x in picks)
    assert set(got) == set(out)
    assert stats.chisquare([got[e] for e in out]).pvalue > 1e-3


def test_random_planner_avoids_flagged_edges(grid):
    start = interior_node(grid)
    out = grid.out_edges(start).tolist()
    kappa = np.zeros(grid.n_edges, dtype=bool)
    kappa[out[:-2]] = True
    p = make_planner("random", grid, alpha=0.01, beta=0.05, rng=np.random.default_rng(1))
    got = Counter(int(p.path(start, kappa)[0]) for _ in range(2000))
    assert set(got) == set(out[-2:])
    assert stats.chisquare([got[e] for e in out[-2:]]).pvalue > 1e-3
    kappa[out] = True  # nowhere safe: still moves, uniformly
    got = Counter(int(p.path(start, kappa)[0]) for _ in range(2000))
    assert set(got) == set(out)


def shortest_len(net: RoadNetwork, a: int, b: int) -> float:
    import networkx as nx

    return nx.shortest_path_length(net.digraph(), a, b, weight="length")


def test_random_goal_reaches_goal_along_valid_chain(grid):
    p = make_planner("random_goal", grid, alpha=0.01, beta=0.05, rng=np.random.default_rng(9))
    assert isinstance(p, RandomGoalPlanner)
    node = 0
    reached = 0
    route = p.path(node)
    goal = p.goal
    assert route[-1] == goal
    assert is_chain(grid, node, route.tolist())
    prefix = route[:-1]
    assert float(grid.length[prefix].sum()) == pytest.approx(shortest_len(grid, node, int(grid.from_node[goal])))
    for _ in range(300):
        e = int(route[0])  # fly one edge, then ask again at its end
        node = int(grid.to_node[e])
        if e == goal and len(route) == 1:
            reached += 1
        new = p.path(node)
        assert len(new) >= 1 and is_chain(grid, node, new.tolist())
        if len(route) > 1:
            assert new.tolist() == route[1:].tolist()  # same route, one edge consumed
        else:
            goal = p.goal  # arrived: a fresh goal, reached by a shortest path
            assert new[-1] == goal
            pre = new[:-1]
            assert float(grid.length[pre].sum()) == pytest.approx(
                shortest_len(grid, node, int(grid.from_node[goal])))
        route = new
    assert reached >= 10


def test_random_goal_uniform_goal_and_off_route_replan(grid):
    p = make_planner("random_goal", grid, alpha=0.01, beta=0.05, rng=np.random.default_rng(2))
    node = 0
    goals = []
    tails = 0
    for _ in range(80 * grid.n_edges):  # bounded: a planner stuck on one route fails below
        r = p.path(node)
        assert r[-1] == p.goal and is_chain(grid, node, r.tolist())
        if len(r) == len(p.route):
            goals.append(p.goal)  # a fresh route
        else:
            tails += 1  # the route passed the goal's end junction earlier: the rest of it
        node = int(grid.to_node[r[-1]])  # fly the whole returned route, then ask at its end
        if len(goals) == 40 * grid.n_edges:
            break
    assert len(goals) == 40 * grid.n_edges
    assert tails > 0  # the ambiguous case (route revisits a junction) was exercised
    got = np.bincount(goals, minlength=grid.n_edges)
    assert stats.chisquare(got).pvalue > 1e-3
    # a UAV that is somewhere else than its route says gets a new route from where it is
    r = p.path(0)
    far = next(v for v in range(grid.n_nodes)
               if v not in set(grid.from_node[r].tolist()) | set(grid.to_node[r].tolist()))
    r2 = p.path(far)
    assert is_chain(grid, far, r2.tolist())


def test_make_planner_rejects_unknown_values(grid):
    rng = np.random.default_rng(0)
    with pytest.raises(UserError, match="greedy"):
        make_planner("greedy", grid, alpha=0.01, beta=0.05, rng=rng)
    with pytest.raises(UserError, match="planner.edge_target.*corridor"):
        make_planner("mi", grid, alpha=0.01, beta=0.05, edge_target="corridor", rng=rng)
    with pytest.raises(ValueError):
        make_planner("mi", grid, alpha=0.6, beta=0.5, rng=rng)
    with pytest.raises(ValueError):
        make_planner("mi", grid, alpha=0.01, beta=0.05, rng=rng).path(0, None, np.zeros(grid.n_edges, bool))


# ------------------------------------------------------------------------ hypothesis properties
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@given(graph_seed=st.integers(0, 2**32 - 1), cost_seed=st.integers(0, 2**32 - 1), horizon=st.integers(1, 5),
       start=st.integers(0, 7))
@settings(max_examples=150, deadline=None)
def test_best_path_properties(graph_seed, cost_seed, horizon, start):
    """On random strongly connected graphs: a valid successor chain, a path by the paper's
    definition, of P edges wherever one exists, at the brute-force optimum cost."""
    net = random_strong_net(graph_seed)
    start = start % net.n_nodes
    costs = np.random.default_rng(cost_seed).random(net.n_edges)
    path = best_path(net, start, costs, horizon, np.random.default_rng(cost_seed))
    k, best, _ = brute_best(net, start, costs, horizon)
    assert is_chain(net, start, path.tolist()) and is_path(net, start, path.tolist())
    assert len(path) == k  # P edges wherever such a path exists, else the longest possible
    assert float(costs[path].sum()) == pytest.approx(best, rel=1e-12, abs=1e-15)
