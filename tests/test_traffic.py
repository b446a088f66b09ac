"""The SUMO target: valid successor chains, uniform turns, one libsumo per process."""

import json
import shutil

import numpy as np
import pytest
from scipy import stats

from cosim.world.network import load_network
from cosim.world.routes import router_routes
from cosim.world.traffic import Traffic


@pytest.fixture(scope="module")
def drive(lab_net):
    """Drive the target for 2 simulated hours of SUMO on the lab grid."""
    tr = Traffic(lab_net, 0.1)
    tr.keep_sequence = True
    tr.start(seed=11, rng=np.random.default_rng(11), max_speed_mps=8.0)
    poses = []
    for k in range(72_000):
        p = tr.step()
        if k % 50 == 0:
            poses.append(p)
    seq = list(tr.edge_sequence)
    reins = tr.reinsertions
    tr.close()
    return seq, poses, reins


def test_target_follows_successor_chain(drive, lab_net):
    seq, poses, reins = drive
    assert len(seq) > 1500
    assert reins == 0  # never removed or teleported
    for a, b in zip(seq, seq[1:]):
        assert b in lab_net.successors(a), (lab_net.edge_ids[a], lab_net.edge_ids[b])
    for p in poses:
        assert 0 <= p.edge < lab_net.n_edges
        assert 0.0 <= p.s <= lab_net.length[p.edge] + 1e-9
        assert p.speed <= 8.0 + 1e-6
        # the pose is on (or, crossing a junction, near) its true edge
        d = np.min(np.hypot(*(lab_net.polyline(p.edge) - [p.x, p.y]).T))
        assert d < 12.0


def test_turns_are_uniform(drive, lab_net):
    """Pooled chi-square over junction choices: each successor equally likely."""
    seq, _, _ = drive
    chi2 = 0.0
    dof = 0
    for e in range(lab_net.n_edges):
        succ = lab_net.successors(e).tolist()
        nxt = [b for a, b in zip(seq, seq[1:]) if a == e]
        if len(succ) < 2 or len(nxt) < 10:
            continue
        counts = np.array([nxt.count(s) for s in succ])
        exp = len(nxt) / len(succ)
        chi2 += ((counts - exp) ** 2 / exp).sum()
        dof += len(succ) - 1
    assert dof > 100
    assert stats.chi2.sf(chi2, dof) > 0.001


def test_one_simulation_per_process(lab_net):
    a = Traffic(lab_net, 0.05)
    b = Traffic(lab_net, 0.05)
    try:
        a.start(seed=1, rng=np.random.default_rng(1), max_speed_mps=5.0)
        with pytest.raises(RuntimeError, match="already running"):
            b.start(seed=1, rng=np.random.default_rng(1), max_speed_mps=5.0)
        # reusing the running one reloads SUMO
        p = a.reset(seed=2, rng=np.random.default_rng(2), max_speed_mps=5.0)
        assert a.time_s == pytest.approx(0.05)
        assert 0 <= p.edge < lab_net.n_edges
    finally:
        a.close()
        b.close()
    b.start(seed=1, rng=np.random.default_rng(1), max_speed_mps=5.0)  # after close, a new one may start
    b.close()


def test_same_seed_same_drive(lab_net):
    runs = []
    for _ in range(2):
        with Traffic(lab_net, 0.05) as tr:
            tr.start(seed=5, rng=np.random.default_rng(5), max_speed_mps=8.0)
            runs.append([(p.x, p.y, p.edge) for p in (tr.step() for _ in range(3000))])
    assert runs[0] == runs[1]


def test_looking_without_upkeep_changes_nothing(lab_net):
    """Pose reads with upkeep=False (the recorder's extra looks) leave SUMO and the turns as they were."""
    def drive(extra_looks):
        with Traffic(lab_net, 0.05) as tr:
            tr.lookahead_s = 0.25
            tr.start(seed=3, rng=np.random.default_rng(3), max_speed_mps=8.0)
            tr.keep_sequence = True
            poses = []
            new_edge_looks = 0
            for _ in range(400):
                if extra_looks:
                    turns, last = tr.turns, poses[-1][2] if poses else -1
                    for _ in range(4):
                        look = tr.advance(1, upkeep=False)
                        new_edge_looks += look.edge != last
                    assert tr.turns == turns  # a look draws no turn, even on a new edge
                    p = tr.advance(1)
                else:
                    p = tr.advance(5)
                poses.append((p.x, p.y, p.edge))
            return poses, list(tr.edge_sequence), tr.turns, new_edge_looks > 0 or not extra_looks

    plain, looked = drive(False), drive(True)
    assert looked[3]  # some looks saw the car on an edge the last upkeep had not seen
    assert plain[:3] == looked[:3]
    with Traffic(lab_net, 0.05) as tr:
        tr.lookahead_s = 0.25
        tr.start(seed=3, rng=np.random.default_rng(3), max_speed_mps=8.0)
        with pytest.raises(ValueError, match="lookahead"):
            tr.advance(6)  # more than the route is sized for


def _drive_trips(net, seed, seconds, dt=0.25, background=0):
    """Drive a ``trips`` target; returns (poses, destinations in the order they were current, sequence, tr)."""
    tr = Traffic(net, dt)
    try:
        tr.lookahead_s = dt
        tr.keep_sequence = True
        tr.start(seed=seed, rng=np.random.default_rng(seed), max_speed_mps=8.0, behaviour="trips",
                 background_vehicles=background, max_time_s=seconds)
        poses, dests, routes = [], [tr.destination], []
        for _ in range(int(seconds / dt)):
            p = tr.step()
            poses.append((p.x, p.y, p.edge, p.speed))
            if tr.destination != dests[-1]:
                dests.append(tr.destination)
            if len(routes) < 5:
                routes.append((p.edge, p.on_junction, tr.target_route()))
        return poses, dests, list(tr.edge_sequence), routes, tr.trip_counters(), tr.reinsertions
    finally:
        tr.close()


def test_trips_target_drives_sumo_routes_to_its_destinations(lab_net):
    """A ``trips`` target reaches each destination by SUMO's route, then draws a new one in the search area."""
    poses, dests, seq, routes, counters, reins = _drive_trips(lab_net, 4, 300.0)
    assert counters["trips_done"] >= 4 and counters["unreachable_destinations"] == 0 and reins == 0
    assert all(a != b for a, b in zip(dests, dests[1:])) and all(lab_net.in_area[d] for d in dests)
    assert max(p[3] for p in poses) <= 8.0 + 1e-6  # target.max_speed_mps caps it
    for edge, on_junction, route in routes:  # the route runs from where the car is to its destination
        assert route[-1] == dests[0] and (on_junction or route[0] == edge)
    # the driven edges: the start edge, then each leg is SUMO's route to the next destination
    for a, b in zip(seq, seq[1:]):
        assert b in lab_net.successors(a)
    legs, at = [], 0
    for d in dests[:counters["trips_done"]]:
        end = seq.index(d, at + 1)
        legs.append(seq[at:end + 1])
        at = end
    ids = lab_net.edge_ids
    answers = router_routes(lab_net.path, [(ids[leg[0]], ids[leg[-1]]) for leg in legs])
    assert [[ids[x] for x in leg] for leg in legs] == [ans[0] for ans in answers]


def test_unreachable_destination_is_skipped_and_counted(fork_net):
    """Destinations on ``spur`` (closed to cars at every way in) are skipped, counted, and never hang a trip."""
    poses, dests, seq, _, counters, reins = _drive_trips(fork_net, 2, 600.0)
    spur = fork_net.index["spur"]
    assert counters["unreachable_destinations"] >= 1 and counters["trips_done"] >= 2
    assert spur not in dests and reins == 0


def test_same_seed_same_trips(lab_net):
    runs = [_drive_trips(lab_net, 9, 90.0, background=3) for _ in range(2)]
    assert runs[0][0] == runs[1][0] and runs[0][1] == runs[1][1]
    other = _drive_trips(lab_net, 10, 90.0)
    assert other[0] != runs[0][0]


def test_a_trip_with_no_reachable_destination_detours_instead_of_hanging(fork_net, tmp_path):
    """A search area holding only ``spur`` and ``spur_back``, which SUMO can reach from nowhere else (the
    one way to spur_back is spur): every draw fails, so after MAX_DRAWS the car takes a random turn it can
    drive and draws again from there, for as long as it runs."""
    net_file = tmp_path / "spur.net.xml"
    shutil.copy(fork_net.path, net_file)
    mid = fork_net.positions_exact(np.arange(fork_net.n_edges), fork_net.length / 2)
    box = [float(v) for v in (*(mid[fork_net.index["spur"]] - 10.0), *(mid[fork_net.index["spur"]] + 10.0))]
    (tmp_path / "spur.meta.json").write_text(json.dumps({"search_area": {"bbox_xy": box}}))
    net = load_network(net_file)
    assert sorted(net.edge_ids[e] for e in np.flatnonzero(net.in_area)) == ["spur", "spur_back"]
    _, dests, _, _, counters, reins = _drive_trips(net, 1, 300.0)
    assert counters["detours"] >= 3 and counters["unreachable_destinations"] >= 3 * 40 and reins == 0
    assert counters["trips_done"] == 0 and dests == [-1]
