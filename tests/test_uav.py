"""UAV kinematics, start positions and altitude-based collision avoidance."""

import math

import numpy as np
import pytest

from cosim.agents.uav import UAVTeam, start_nodes


def test_start_nodes_opposite_corners_first_and_distinct(lab_net):
    x0, y0, x1, y1 = lab_net.bbox
    nodes = start_nodes(lab_net, 8)
    assert len(set(nodes.tolist())) == 8
    xy = lab_net.node_xy[nodes]
    assert np.allclose(xy[0], [0, 0]) and np.allclose(xy[1], [120, 120])  # SW then NE
    assert np.allclose(xy[2], [0, 120]) and np.allclose(xy[3], [120, 0])  # NW, SE
    # the others sit on the perimeter
    for x, y in xy[4:]:
        assert min(abs(x - 0), abs(x - 120), abs(y - 0), abs(y - 120)) < 1e-9
    with pytest.raises(ValueError):
        start_nodes(lab_net, 26)  # 25 junctions


def test_flies_along_edges_at_speed_and_asks_for_plans(lab_net):
    team = UAVTeam(lab_net, 1, speed_mps=10.0, altitude_m=20.0, collision_radius_m=5.0)
    assert team.step(0.0).tolist() == [0]  # at its start junction: needs a first plan
    v = int(team.node[0])
    e = int(lab_net.out_edges(v)[0])
    team.set_path(0, [e])
    L = lab_net.length[e]
    t, asked = 0.0, []
    while not asked:
        asked = team.step(0.05).tolist()
        t += 0.05
    assert t == pytest.approx(math.ceil(L / 0.5) * 0.05)
    assert team.distance_m[0] == pytest.approx(L, abs=0.05)  # chords between ticks cut corners
    np.testing.assert_allclose(team.xy[0], lab_net.node_xy[lab_net.to_node[e]], atol=1e-9)
    # the overshoot is carried onto the next edge
    carry = team.carry[0]
    nxt = int(lab_net.out_edges(int(team.node[0]))[0])
    team.set_path(0, [nxt])
    team.step(0.05)
    assert team.s[0] == pytest.approx(carry + 0.5)
    bad = next(k for k in range(lab_net.n_edges) if lab_net.from_node[k] != team.node[0])
    with pytest.raises(ValueError):
        team.set_path(0, [bad])  # does not start at its junction


def test_climbs_to_avoidance_altitude_when_close(lab_net):
    team = UAVTeam(lab_net, 2, speed_mps=10.0, altitude_m=20.0, collision_radius_m=5.0, avoidance_step_m=3.0,
                   climb_rate_mps=3.0, start_xy=np.array([[0.0, 0.0], [3.0, 0.0]]))
    from cosim.agents.uav import fly

    assert (team.edge == -1).all()  # both waiting at their positions (step 0): only the altitude loop acts
    for _ in range(200):
        fly(team.arrays, 0.05, lab_net.arrays, team.r_c, team.cruise, team.climb, 1.0)
    assert team.avoiding.all()
    assert team.xyz[0, 2] == pytest.approx(23.0, abs=0.05)
    assert team.xyz[1, 2] == pytest.approx(26.0, abs=0.05)
    # the climb rate is saturated: never more than climb_rate * dt per tick
    team2 = UAVTeam(lab_net, 2, speed_mps=10.0, altitude_m=20.0, collision_radius_m=50.0, avoidance_step_m=30.0,
                    climb_rate_mps=3.0, start_xy=np.array([[0.0, 0.0], [3.0, 0.0]]))
    z0 = team2.xyz[:, 2].copy()
    team2.step(0.05)
    assert np.all(team2.xyz[:, 2] - z0 <= 3.0 * 0.05 + 1e-12)
    assert np.all(team2.xyz[:, 2] > z0)
