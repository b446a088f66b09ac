"""Tests of the eig planner (cosim.planning.eig): its score against a brute-force computation, team
coordination, staying on the network, and its settings in a real trial."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.agents.camera import footprint_half_sizes, in_footprint
from cosim.config.scenario import Scenario, load_scenario
from cosim.engine import planner_args
from cosim.planning import ParticleView, PlanView, TeamPlan, binary_mi, make_planner

from test_planner import make_net


def scenario(**planner) -> Scenario:
    over = ["agents.speed_mps=10.0", "agents.altitude_m=20.0", "camera.alpha=0.01", "camera.beta=0.05",
            "target.max_speed_mps=4.0", "filter.speed_noise_mps=1.0", "agents.count=2", "planner.kind=eig"]
    return load_scenario(None, over + [f"planner.{k}={str(v).lower() if isinstance(v, bool) else v}"
                                       for k, v in planner.items()])


def planner_for(net, sc, seed=3, uav=0):
    return make_planner("eig", net, rng=np.random.default_rng(seed), uav=uav, **planner_args(sc, 0.0))


def view_for(net, node, particles, t=0.0, plans=None, uav=0, next_frame_s=0.1):
    E = net.n_edges
    return PlanView(uav=uav, t=t, node=node, net=net, c_opt=0.48, pmf=np.zeros(E), xyz=np.zeros(3), yaw=0.0,
                    team_xyz=np.zeros((2, 3)), known=np.zeros(2, dtype=bool), kappa=lambda: np.zeros(E, dtype=bool),
                    team_paths=dict, particles=lambda: particles, team_plans=lambda: dict(plans or {}),
                    next_frame_s=next_frame_s)


def random_particles(net, n, rng, v=None):
    e = rng.integers(net.n_edges, size=n).astype(np.int32)
    s = rng.random(n) * net.length[e]
    vv = rng.random(n) * 4.0 if v is None else np.full(n, float(v))
    w = rng.random(n)
    return ParticleView(e, s, vv, w / w.sum())


def brute_score(net, sc, la, path, mode="eig"):
    """The score of module docstring step 3 with plain loops: frames located by walking the path, footprints
    by cosim.agents.camera.in_footprint, the sensor's information by binary_mi."""
    alpha, beta, v = sc.camera.alpha, sc.camera.beta, sc.agents.speed_mps
    along, across = footprint_half_sizes(sc.agents.altitude_m, tuple(sc.camera.fov_deg))
    w = la.w.copy()
    W = la.W  # the sample's mass and the mass out of reach
    pnd, score = 1.0, 0.0
    for k in range(la.n_frames):
        d = v * (la.first_off + k * la.frame_dt)
        where = None
        for e in path:
            if d < net.length[e]:
                where = (e, d)
                break
            d -= net.length[e]
        if where is None:
            break
        e, s = where
        xy = net.positions(np.array([e]), np.array([s]))[0]
        a, b = net.polyline(e)[0], net.polyline(e)[-1]
        yaw = math.atan2(b[1] - a[1], b[0] - a[0])
        pts = np.c_[la.px[:, k], la.py[:, k]][None]
        inside = in_footprint(pts, xy[None], np.array([yaw]), np.array([sc.agents.altitude_m]),
                              tuple(sc.camera.fov_deg))[0]
        C = w[inside].sum() / W
        if C <= 0:
            continue
        score += pnd * (binary_mi(C, alpha, beta) if mode == "eig" else C * (1 - beta))
        pnd *= C * beta + (1 - C) * (1 - alpha)
        W -= w[inside].sum() * (1 - beta / (1 - alpha))
        w[inside] *= beta / (1 - alpha)
    return score


# a small two-way grid: 3 x 2 junctions, 40 m blocks
GRID_XY = np.array([[0, 0], [40, 0], [80, 0], [0, 40], [40, 40], [80, 40]], dtype=float)
GRID_ARCS = [(0, 1), (1, 2), (3, 4), (4, 5), (0, 3), (1, 4), (2, 5)]


def grid_net():
    return make_net(6, GRID_ARCS + [(b, a) for a, b in GRID_ARCS], node_xy=GRID_XY, turns=True)


@pytest.mark.parametrize("mode", ["eig", "detect"])
def test_score_equals_brute_force(mode):
    net = grid_net()
    sc = scenario(horizon_edges=3, horizon_s=9.0, samples=64, score=mode)
    pl = planner_for(net, sc)
    rng = np.random.default_rng(11)
    view = view_for(net, 0, random_particles(net, 500, rng))
    la = pl.lookahead(view)
    paths, lens, scores, nk = pl.candidates(0, la, np.zeros(net.n_edges, dtype=bool))
    assert len(paths) >= 4 and (scores > 0).sum() >= 3  # enough particles in view that the test means something
    for p, n, s in zip(paths, lens, scores):
        assert s == pytest.approx(brute_score(net, sc, la, p[:n].tolist(), mode), rel=1e-9, abs=1e-15)


def test_candidates_are_every_path_within_the_bounds():
    net = grid_net()
    sc = scenario(horizon_edges=2, horizon_s=60.0, samples=8)
    pl = planner_for(net, sc)
    la = pl.lookahead(view_for(net, 4, random_particles(net, 50, np.random.default_rng(1))))
    paths, lens, _, _ = pl.candidates(4, la, np.zeros(net.n_edges, dtype=bool))
    got = {tuple(p[:n]) for p, n in zip(paths, lens)}
    want = set()
    for e1 in net.out_edges(4):
        for e2 in net.out_edges(int(net.to_node[e1])):
            if net.to_node[e2] != net.to_node[e1]:
                want.add((int(e1), int(e2)))
    assert got == want  # 3 out-edges at 4, each leading on to 2 or 3 junctions: two-edge simple paths
    # a 40 m edge at 10 m/s is 4 s: a 5 s horizon ends every path with its second edge, a 3 s one with its first
    sc = scenario(horizon_edges=2, horizon_s=3.0, samples=8)
    pl = planner_for(net, sc)
    la = pl.lookahead(view_for(net, 4, random_particles(net, 50, np.random.default_rng(1))))
    _, lens, _, _ = pl.candidates(4, la, np.zeros(net.n_edges, dtype=bool))
    assert set(lens.tolist()) == {1}


def test_coordination_sends_the_second_uav_elsewhere():
    """Two UAVs at the same junction, same belief, same random state: with coordination the second counts
    the first's planned looks and takes the other street; without, both take the same one."""
    net = grid_net()
    # static target belief: 60 % on the street 1 -> 2 (either way), 40 % on 1 -> 4
    e12 = [e for e in range(net.n_edges) if (net.from_node[e], net.to_node[e]) == (1, 2)][0]
    e14 = [e for e in range(net.n_edges) if (net.from_node[e], net.to_node[e]) == (1, 4)][0]
    n = 400
    edge = np.r_[np.full(240, e12), np.full(160, e14)].astype(np.int32)
    s = np.r_[np.linspace(5, 35, 240), np.linspace(5, 35, 160)]
    part = ParticleView(edge, s, np.zeros(n), np.full(n, 1.0 / n))
    firsts = {}
    for coordinate in (False, True):
        sc = scenario(horizon_edges=1, horizon_s=8.0, samples=128, coordinate=coordinate)
        sc.filter.speed_noise_mps = 0.0
        a, b = planner_for(net, sc, seed=5, uav=0), planner_for(net, sc, seed=5, uav=1)
        pa = a.plan(view_for(net, 1, part, uav=0))
        plans = {0: TeamPlan(0, 0.0, pa.astype(np.int64), 0.0)} if coordinate else {}
        pb = b.plan(view_for(net, 1, part, uav=1, plans=plans))
        firsts[coordinate] = (int(pa[0]), int(pb[0]))
    assert firsts[False] == (e12, e12)
    assert firsts[True] == (e12, e14)


def test_team_plan_now_follows_the_sender():
    net = grid_net()
    plan = TeamPlan(0, 10.0, np.array([0, 1], dtype=np.int64), 30.0)  # 30 m along edge 0 (40 m), then edge 1
    assert plan.now(10.0, 10.0, net)[1] == 30.0
    edges, s = plan.now(11.5, 10.0, net)
    assert edges.tolist() == [1] and s == pytest.approx(5.0)
    assert len(plan.now(20.0, 10.0, net)[0]) == 0


def test_plans_stay_on_the_network(aguascalientes_downtown):
    from cosim.world.network import load_network

    net = load_network(aguascalientes_downtown.net_path)
    sc = scenario(horizon_edges=6, horizon_s=20.0, samples=64, beam=16)
    sc.agents.altitude_m = 40.0
    pl = planner_for(net, sc)
    rng = np.random.default_rng(2)
    starts = np.flatnonzero(np.diff(net.node_out_ptr) > 0)
    for node in rng.choice(starts, 40, replace=False):
        path = pl.plan(view_for(net, int(node), random_particles(net, 1000, rng)))
        assert len(path) >= 1 and net.from_node[path[0]] == node
        assert all(net.to_node[a] == net.from_node[b] for a, b in zip(path[:-1], path[1:]))
        verts = [int(node)] + net.to_node[path].tolist()
        assert len(set(verts[:-1])) == len(verts) - 1  # simple, but for a final return to the start
        assert len(path) <= 6 and net.length[path[:-1]].sum() < 10.0 * 20.25
    # far from every particle the UAV heads for the mass instead of wandering
    far = ParticleView(np.zeros(10, dtype=np.int32), np.zeros(10), np.zeros(10), np.full(10, 0.1))
    d_start = np.hypot(*(net.node_xy[starts] - net.positions(np.array([0]), np.array([0.0]))[0]).T)
    node = int(starts[np.argmax(d_start)])
    path = pl.plan(view_for(net, node, far))
    assert pl.last_candidates[2].max() == 0.0
    end = net.node_xy[net.to_node[path[-1]]]
    assert np.hypot(*(end - net.positions(np.array([0]), np.array([0.0]))[0])) < d_start.max()


def test_settings_are_checked():
    from cosim.common.errors import UserError
    from cosim.config.scenario import load_scenario

    for key, value in (("planner.score", "'best'"), ("planner.samples", "0"), ("planner.horizon_s", "0"),
                       ("planner.beam", "0")):
        with pytest.raises(UserError, match=key):
            load_scenario(None, [f"{key}={value}"])


def test_coordination_in_a_trial_sends_plans_only_when_on():
    import cosim

    # fusion "none" sends headers only (32 bytes): what a plan adds is then exact
    base = ["planner.kind=eig", "sim.max_time_s=40", "agents.count=3", "comms.fusion=none"]
    runs = {}
    for coord, radius in ((False, "1.0"), (True, "1.0"), (True, "0.0")):
        over = base + [f"planner.coordinate={str(coord).lower()}", f"comms.radius_frac={radius}"]
        with cosim.Simulation(cosim.load_scenario(None, over), seed=4) as sim:
            s = sim.run()
            runs[coord, radius] = (s, [dict(d) for d in sim.team_state.inbox], sim.tick * sim.dt)
    (off, inbox_off, _), (on, inbox_on, t_end) = runs[False, "1.0"], runs[True, "1.0"]
    inbox_alone = runs[True, "0.0"][1]
    assert all(not d for d in inbox_off) and all(not d for d in inbox_alone)  # no radio: every UAV plans alone
    for i, d in enumerate(inbox_on):
        assert sorted(d) == [j for j in range(3) if j != i]
        assert all(p.t <= t_end and len(p.edges) >= 1 for p in d.values())
    # a plan adds 4 bytes per edge and 8 for the position along the first one to every message
    per_msg = lambda s: [a["bytes_sent"] / a["messages_sent"] for a in s["agents"]]  # noqa: E731
    assert per_msg(off) == [32.0] * 3
    assert all(b >= 32 + 4 + 8 for b in per_msg(on))
