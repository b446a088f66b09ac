"""Route tables from SUMO's router: the turn model, the next-hop table and their caches (real SUMO, real files)."""

import json
import shutil

import numpy as np
import pytest

from cosim.common.errors import UserError
from cosim.world import routes
from cosim.world.network import load_network
from cosim.world.routes import router_routes

ROUTES = 1000


@pytest.fixture(scope="module")
def fork_turns(fork_net):
    return routes.turn_model(fork_net, ROUTES)


def test_turn_model_puts_the_fast_turn_first(fork_net, fork_turns):
    """From ``in``, every trip east takes fast1 (the only fast way); slow gets the trips that end on it."""
    tm, net = fork_turns, fork_net
    assert tm.ptr is net.succ_ptr and tm.succ is net.succ
    e = net.index["in"]
    block = slice(net.succ_ptr[e], net.succ_ptr[e + 1])
    p = dict(zip((net.edge_ids[b] for b in net.succ[block]), tm.prob[block]))
    assert p["fast1"] > 0.6 and p["fast1"] > 5 * p["slow"]
    assert p["spur"] > 0.0  # smoothing: no allowed turn has probability 0 (no route takes this one)
    # every block is a distribution, and cum its running sum ending at exactly 1
    src = np.repeat(np.arange(net.n_edges), np.diff(net.succ_ptr))
    np.testing.assert_allclose(np.bincount(src, weights=tm.prob), 1.0)
    assert np.all(tm.cum[net.succ_ptr[1:] - 1] == 1.0)
    # trips to spur have no route (its connections are closed to cars): skipped and counted
    assert tm.skipped_pairs > 0 and tm.routes + tm.skipped_pairs == ROUTES
    # the second call reads the cache beside the net
    path = routes.cache_path(net, "turn_model", f"r{ROUTES}")
    assert path.exists()
    again = routes.turn_model(net, ROUTES)
    assert np.array_equal(again.prob, tm.prob) and again.skipped_pairs == tm.skipped_pairs


def test_a_cache_from_another_network_or_version_is_a_user_error(fork_net, fork_turns, lab_net, tmp_path):
    src = routes.cache_path(fork_net, "turn_model", f"r{ROUTES}")
    foreign = routes.cache_path(lab_net, "turn_model", f"r{ROUTES}")
    shutil.copy(src, foreign)
    try:
        with pytest.raises(UserError, match="another network") as err:
            routes.turn_model(lab_net, ROUTES)
        assert err.value.file == str(foreign)
    finally:
        foreign.unlink()
    # the same net in another place, whose cache carries another version stamp
    (tmp_path / "copy").mkdir()
    copy = load_network(shutil.copy(fork_net.path, tmp_path / "copy" / "fork.net.xml"))
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta["stamp"]["version"] = routes.ROUTES_VERSION + 1
    stale = routes.cache_path(copy, "turn_model", f"r{ROUTES}")
    routes._save(stale, arrays, meta)
    with pytest.raises(UserError, match="another version stamp") as err:
        routes.turn_model(copy, ROUTES)
    assert err.value.file == str(stale)


def test_next_hop_table_marks_the_unreachable_destination(fork_net):
    tbl = routes.destinations(fork_net)
    net = fork_net
    assert not tbl.sampled and len(tbl.dest) == net.n_edges  # no search area: every edge is a destination
    assert tbl.dropped_arcs == 3  # in, back and spur_back -> spur: closed to cars
    j = tbl.dest_index[net.index["spur"]]
    col = tbl.next_edge[:, j]
    assert col[net.index["spur"]] == routes.ARRIVED
    assert np.all(np.delete(col, net.index["spur"]) == routes.NO_ROUTE)
    assert routes.follow(tbl, net.index["in"], net.index["east"]) == [net.index[e] for e in
                                                                      ("in", "fast1", "fast2", "east")]


def test_next_hop_routes_are_sumo_routes(aguascalientes_downtown):
    """Following the table gives SUMO's own route, on a real city, for a sample of pairs."""
    net = load_network(aguascalientes_downtown.net_path)
    tbl = routes.destinations(net)
    assert not tbl.sampled and np.array_equal(tbl.dest, np.flatnonzero(net.in_area))
    assert tbl.next_edge.dtype == np.int32 and tbl.next_edge.shape == (net.n_edges, len(tbl.dest))
    assert tbl.check_pairs > 150 and tbl.check_identical == tbl.check_pairs  # the build's own check
    assert tbl.dest_cum[-1] == 1.0 and np.all(np.diff(tbl.dest_cum) > 0)
    # every entry is a successor of its edge, or the destination itself
    hop = tbl.next_edge
    assert np.all(hop[tbl.dest, np.arange(len(tbl.dest))] == routes.ARRIVED)
    e, j = np.nonzero(hop >= 0)
    allowed = {(a, int(b)) for a in range(net.n_edges) for b in net.successors(a)}
    assert all((int(a), int(b)) in allowed for a, b in zip(e[::97], hop[e[::97], j[::97]]))
    # an independent sample of pairs, asked of SUMO's router
    rng = np.random.default_rng(5)
    pairs = [(int(o), int(d)) for o, d in zip(rng.integers(net.n_edges, size=60), rng.choice(tbl.dest, 60))]
    answers = router_routes(net.path, [(net.edge_ids[o], net.edge_ids[d]) for o, d in pairs])
    for (o, d), ans in zip(pairs, answers):
        assert [net.edge_ids[x] for x in routes.follow(tbl, o, d)] == ans[0]


def test_turn_model_filter_takes_the_turns_the_model_gives(fork_net, fork_turns):
    """``filter.motion = "turn_model"``: particles that pass the end of ``in`` leave it by each turn in the
    model's proportions (the paper's uniform turns without it: 1 / deg each), one uniform per particle still."""
    from cosim.belief.particles import ParticleBank

    net, tm = fork_net, fork_turns
    e = net.index["in"]
    block = slice(net.succ_ptr[e], net.succ_ptr[e + 1])
    N = 40_000
    shares = {}
    for name, cum in (("model", tm.cum), ("uniform", None)):
        bank = ParticleBank(net, 1, N, max_speed_mps=4.0, speed_noise_mps=0.0, rng=np.random.default_rng(5),
                            turn_cum=cum)
        bank.edge = e
        bank.s = net.length[e] - 0.5
        bank.v = 1.0  # 1 m past the junction: on the next edge, never beyond it
        bank.predict(1.0)
        shares[name] = np.array([(bank.edge[0] == b).mean() for b in net.succ[block]])
    sd = np.sqrt(tm.prob[block] * (1 - tm.prob[block]) / N)
    np.testing.assert_array_less(np.abs(shares["model"] - tm.prob[block]), 4 * sd + 1e-12)
    np.testing.assert_allclose(shares["uniform"], 1.0 / len(shares["uniform"]), atol=0.01)
    with pytest.raises(ValueError, match="turn_cum"):
        ParticleBank(net, 1, 4, max_speed_mps=4.0, rng=np.random.default_rng(0), turn_cum=tm.cum[:-1])


def test_trips_target_and_turn_model_filter_in_a_trial(tmp_path):
    """``target.behaviour = "trips"`` and ``filter.motion = "turn_model"`` run from ``cosim run``: the summary
    counts the target's trips; the same seeds give the same summary; an unknown model is refused, naming the key."""
    import cosim

    over = ["target.behaviour=trips", "filter.motion=turn_model", "filter.turn_model_routes=200",
            "sim.max_time_s=120", "agents.count=2", "camera.enabled=false"]  # no capture: the whole 120 s
    sc = cosim.load_scenario(None, over)
    with cosim.Simulation(sc, 3) as sim:
        a = sim.run()
    with cosim.Simulation(sc, 3) as sim:
        b = sim.run()
    for s in (a, b):
        s.pop("timing")
    assert a == b and a["status"] == "censored"
    assert a["target"]["behaviour"] == "trips" and a["target"]["trips_done"] >= 1
    with cosim.Simulation(cosim.load_scenario(None, ["sim.max_time_s=1"]), 3) as sim:
        assert "target" not in sim.run()  # the default summary is unchanged
    with pytest.raises(cosim.UserError, match="filter.motion"):
        cosim.load_scenario(None, ["filter.motion=destination"])


def test_destinations_particle_drives_the_routers_route_and_draws_anew_on_arrival(fork_net):
    """``filter.motion = "destinations"``: a particle bound for ``east`` from ``in`` drives SUMO's own route
    there (in, fast1, fast2, east); at the end of ``east`` it draws another destination and goes on by that
    one's route."""
    from cosim.belief.particles import ParticleBank

    net = fork_net
    tbl = routes.destinations(net)
    bank = ParticleBank(net, 1, 1, max_speed_mps=10.0, speed_noise_mps=0.0, rng=np.random.default_rng(4),
                        next_hop=tbl)
    assert bank.dest.shape == (1, 1)
    bank.edge, bank.s, bank.v = net.index["in"], 0.0, 10.0
    bank.dest = tbl.dest_index[net.index["east"]]
    seen, dests = [net.index["in"]], []
    for _ in range(1200):  # 5 m per step: 6 km
        bank.predict(0.5)
        e = int(bank.edge[0, 0])
        if e != seen[-1]:
            assert e in net.successors(seen[-1])
            seen.append(e)
            dests.append(int(bank.dest[0, 0]))
    sumo = router_routes(net.path, [("in", "east")])[0][0]
    assert [net.edge_ids[e] for e in seen[:4]] == sumo == ["in", "fast1", "fast2", "east"]
    after = dests[3:]  # destinations held after arriving at east
    assert after and after[0] != tbl.dest_index[net.index["east"]]
    assert len(seen) > 10
    for a, b, j in zip(seen, seen[1:], dests):  # every hop is the next hop to the destination held after it
        assert tbl.next_edge[a, j] == b


def test_destinations_without_a_route_are_drawn_again_never_a_hang(fork_net):
    """Particles bound for ``spur`` (no connection into it is open to cars: no route from anywhere) draw other
    destinations at the next junction and never drive onto ``spur``; the prior draws destinations with their
    weights; resampling carries each particle's destination with it, and eq. 28's relocated particles draw
    one."""
    from cosim.belief.particles import ParticleBank

    net = fork_net
    tbl = routes.destinations(net)
    N = 20_000
    bank = ParticleBank(net, 1, N, max_speed_mps=4.0, speed_noise_mps=0.0, rng=np.random.default_rng(8),
                        next_hop=tbl)
    p = np.diff(tbl.dest_cum, prepend=0.0)
    share = np.bincount(bank.dest[0], minlength=len(p)) / N
    np.testing.assert_array_less(np.abs(share - p), 4 * np.sqrt(p * (1 - p) / N) + 1e-12)
    spur = tbl.dest_index[net.index["spur"]]
    bank.edge, bank.s, bank.v = net.index["in"], net.length[net.index["in"]] - 0.5, 1.0
    bank.dest = spur
    bank.predict(1.0)
    assert np.all(bank.dest[0] != spur) and not np.any(bank.edge[0] == net.index["spur"])
    assert set(np.unique(bank.edge[0])) <= set(net.successors(net.index["in"]))
    # resampling: each particle's (edge, s, destination) is one of the originals
    bank.uniform_prior()
    before = set(zip(bank.edge[0].tolist(), bank.s[0].tolist(), bank.dest[0].tolist()))
    bank.w = np.random.default_rng(1).pareto(1.0, N)[None, :]
    bank.w /= bank.w.sum()
    assert bank.resample_if_needed()[0]
    after = list(zip(bank.edge[0].tolist(), bank.s[0].tolist(), bank.dest[0].tolist()))
    assert set(after) <= before and len(set(after)) < N
    # eq. 28: mass on an edge with no particle moves particles there, each with a destination drawn
    bank.uniform_prior()
    empty = net.index["spur_back"]
    bank.edge[0][bank.edge[0] == empty] = net.index["in"]
    fused = bank.histogram_one(0) * 0.5
    fused[empty] += 0.5
    dest0 = bank.dest[0].copy()
    moved = bank.apply_pmf(0, fused)
    on = bank.edge[0] == empty
    assert moved == on.sum() > 0 and np.all((bank.dest[0] >= 0) & (bank.dest[0] < len(tbl.dest)))
    assert (bank.dest[0][on] != dest0[on]).any()


def test_destinations_filter_in_a_trial_every_rule(tmp_path):
    """The destinations model from the API with a trips target: the same seeds give the same summary, and the
    centralized rule's team filter follows the same model."""
    import cosim

    over = ["target.behaviour=trips", "filter.motion=destinations", "sim.max_time_s=30", "agents.count=2"]
    runs = []
    for fusion in ("hellinger", "hellinger", "centralized"):
        with cosim.Simulation(cosim.load_scenario(None, over + [f"comms.fusion={fusion}"]), 5) as sim:
            sim.reset()
            assert sim.parts.backend.bank.next_hop is not None
            if fusion == "centralized":
                assert sim.parts.rule.team.next_hop is sim.parts.backend.bank.next_hop
            s = sim.run()
        s.pop("timing")
        runs.append(s)
    assert runs[0] == runs[1] and runs[0]["target"]["behaviour"] == "trips"
