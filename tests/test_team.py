"""Team coordination (cosim.planning.team): the graph Voronoi partition, the sequential plans' negative looks, and
the modes in whole trials (messages, bytes, the default unchanged)."""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.planning import PlanView, TeamPlan, make_planner
from cosim.planning.team import TeamView, edge_owners, voronoi_owners

from test_planner import make_net


def grid_net(n: int = 4, block: float = 100.0):
    """An n x n grid of junctions with two-way streets."""
    xy = np.array([[block * (k % n), block * (k // n)] for k in range(n * n)], dtype=float)
    arcs = []
    for k in range(n * n):
        x, y = k % n, k // n
        if x + 1 < n:
            arcs += [(k, k + 1), (k + 1, k)]
        if y + 1 < n:
            arcs += [(k, k + n), (k + n, k)]
    return make_net(n * n, arcs, node_xy=xy)


def view(net, uav, node, pmf, team, plans=None, t=0.0):
    E = net.n_edges
    return PlanView(uav=uav, t=t, node=node, net=net, c_opt=0.48, pmf=pmf, xyz=np.zeros(3), yaw=0.0,
                    team_xyz=np.zeros((2, 3)), known=np.ones(2, dtype=bool), kappa=lambda: np.zeros(E, dtype=bool),
                    team_paths=dict, team_plans=lambda: dict(plans or {}), team=lambda: team)


def test_the_voronoi_partition_gives_each_junction_to_the_nearest_uav_along_the_flight_graph():
    net = grid_net(4)
    owner, dist = voronoi_owners(net.node_out_ptr, net.node_out, net.to_node, net.length,
                                 np.array([0, 15], dtype=np.int64), np.array([0, 1], dtype=np.int64))
    manhattan = lambda k, s: 100.0 * (abs(k % 4 - s % 4) + abs(k // 4 - s // 4))  # noqa: E731
    for k in range(16):
        d0, d1 = manhattan(k, 0), manhattan(k, 15)
        assert dist[k] == pytest.approx(min(d0, d1))
        assert owner[k] == (0 if d0 <= d1 else 1)  # ties (the anti-diagonal) to the first source
    own = edge_owners(net, net.node_xy[[15, 0]], np.array([1, 0]))  # the same, given in another order
    assert np.array_equal(own, owner[net.from_node])


def test_under_partition_two_uavs_on_one_belief_never_plan_into_the_same_cell():
    """Two UAVs at opposite corners, one shared belief (the same pmf, heaviest in UAV 1's half) and a partition
    weight of 0: each plans only edges of its own cell, and the cells are disjoint."""
    net = grid_net(4)
    rng = np.random.default_rng(5)
    pmf = rng.random(net.n_edges)
    pmf[net.node_xy[net.from_node, 0] > 150] *= 5.0  # most of the mass on UAV 1's side
    pmf /= pmf.sum()
    xy = {0: net.node_xy[0], 1: net.node_xy[15]}
    paths = {}
    for i, other in ((0, 1), (1, 0)):
        team = TeamView("partition", 0.0, i, net, xy[i], {other: (0.0, np.r_[xy[other], 40.0])})
        pl = make_planner("mi", net, alpha=0.01, beta=0.05, rng=np.random.default_rng(i), horizon_edges=3,
                          team="partition")
        paths[i] = pl.plan(view(net, i, 0 if i == 0 else 15, pmf, team))
        assert len(paths[i]) == 3 and (team.owners[paths[i]] == i).all(), (i, paths[i], team.owners[paths[i]])
    assert not set(paths[0].tolist()) & set(paths[1].tolist())
    cells = TeamView("partition", 0.0, 0, net, xy[0], {1: (0.0, np.r_[xy[1], 40.0])}).owners
    assert set(cells.tolist()) == {0, 1} and (cells == 0).sum() > 8 and (cells == 1).sum() > 8  # two real halves


def test_under_sequential_the_second_uav_avoids_the_first_ones_planned_edge_when_its_score_says_so():
    """From one junction two one-edge plans: edge a holds mass near C_opt (the best), edge b less. Alone, UAV 1
    takes a; hearing that UAV 0 will fly a (its planned look comes back negative: a keeps ~β of its mass), it
    takes b. When a's mass is far above b's, a stays the better plan even after the negative look."""
    net = make_net(3, [(0, 1), (0, 2), (1, 0), (2, 0)])
    a, b = 0, 1
    pmf = np.zeros(net.n_edges)
    pmf[a], pmf[b], pmf[2], pmf[3] = 0.45, 0.30, 0.15, 0.10
    plan0 = {0: TeamPlan(0, 0.0, np.array([a], dtype=np.int64), 0.0)}
    pl = make_planner("mi", net, alpha=0.01, beta=0.05, rng=np.random.default_rng(1), horizon_edges=1,
                      team="sequential", uav=1, n_uavs=2)
    seq = TeamView("sequential", 1.0, 1, net, np.zeros(2), {})
    assert pl.plan(view(net, 1, 0, pmf, seq)).tolist() == [a]  # no plan received: the best edge
    assert pl.plan(view(net, 1, 0, pmf, seq, plans=plan0)).tolist() == [b]
    masses = pl.team_masses(view(net, 1, 0, pmf, seq, plans=plan0), pmf)
    ratio = (masses[a] / pmf[a]) / (masses[b] / pmf[b])
    assert ratio == pytest.approx(0.05 / 0.99)  # β inside the planned look, 1 - α outside
    heavy = pmf.copy()
    heavy[a], heavy[b] = 0.9, 0.0001  # after the look a holds ~0.31, b ~0.0007: a is still nearer C_opt
    heavy /= heavy.sum()
    assert pl.plan(view(net, 1, 0, heavy, seq, plans=plan0)).tolist() == [a]


@pytest.fixture(scope="module")
def team_runs():
    """Three UAVs on grid9 for 60 s under each team mode, starting side by side, with fusion "none"
    (headers only) and "hellinger"."""
    out = {}
    for fusion in ("none", "hellinger"):
        base = ["network.name=grid9", "agents.count=3", "comms.radius_frac=1.0", "sim.max_time_s=60",
                f"comms.fusion={fusion}", "agents.start=[[228, 240], [240, 240], [252, 240]]"]
        for mode in ("independent", "sequential", "partition"):
            sc = cosim.load_scenario("scenarios/paper_sim_grid9.toml", base + [f"planner.team={mode}"])
            with cosim.Simulation(sc, 4) as sim:
                out[fusion, mode] = sim.run()
                out[fusion, mode]["final_xy"] = sim.state.uav_xyz[:, :2].round(3).tolist()
    return out


def test_team_modes_in_trials_carry_what_they_need(team_runs):
    """fusion "none" sends headers only (32 bytes a message): sequential adds each plan (4 bytes per edge + 8),
    partition nothing (the header's pose is what it uses). From side by side on one fused belief (hellinger) the
    three modes fly the team three ways."""
    per_msg = {m: [a["bytes_sent"] / a["messages_sent"] for a in s["agents"]] for (f, m), s in team_runs.items()
               if f == "none"}
    assert per_msg["independent"] == per_msg["partition"] == [32.0] * 3
    assert all(b >= 32 + 4 + 8 for b in per_msg["sequential"])
    assert all(s["status"] in ("captured", "censored") and s["sim_time_s"] > 0 for s in team_runs.values())
    ends = {m: str(s["final_xy"]) for (f, m), s in team_runs.items() if f == "hellinger"}
    assert len(set(ends.values())) == 3  # three modes, three different flights


def test_planner_coordinate_is_team_sequential_and_bad_modes_are_exit_2():
    sc = cosim.load_scenario(None, ["planner.coordinate=true"])
    assert sc.planner.team == "sequential"
    for over, key in ((["planner.team=clever"], "planner.team"), (["planner.partition_weight=1.5"],
                                                                   "planner.partition_weight"),
                      (["planner.coordinate=true", "planner.team=partition"], "planner.coordinate")):
        with pytest.raises(cosim.UserError, match=key):
            cosim.load_scenario(None, over)
