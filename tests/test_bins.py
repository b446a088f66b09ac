"""Sub-edge bins (``comms.bins_m``): the cells, eq. 27-28 per bin against the closed form, relocation within a
bin, and whole-edge results when every edge is one bin."""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.belief.bins import Bins
from cosim.belief.particles import ParticleBank
from test_planner import make_net


def three_edges():
    return make_net(3, [(0, 1), (1, 2), (2, 0)], lengths=[100.0, 30.0, 25.0])


def test_bins_cut_each_edge_into_equal_pieces_no_longer_than_bins_m():
    net = three_edges()
    b = Bins(net, 25.0)
    assert b.n == 7 and b.ptr.tolist() == [0, 4, 6, 7] and b.edge.tolist() == [0, 0, 0, 0, 1, 1, 2]
    np.testing.assert_allclose(b.length, [25, 25, 25, 25, 15, 15, 25])
    np.testing.assert_allclose(b.start, [0, 25, 50, 75, 0, 15, 0])
    # a point's bin is the piece it lies in; an edge's end belongs to its last bin
    assert b.of(np.array([0, 0, 0, 1, 1, 2]), np.array([0.0, 24.999, 25.0, 15.0, 30.0, 25.0])).tolist() == \
        [0, 0, 1, 5, 5, 6]
    np.testing.assert_array_equal(b.to_edges(np.arange(7.0)), [0 + 1 + 2 + 3, 4 + 5, 6])
    whole = Bins(net, 0.0)
    assert whole.n == 3 and not whole.on and whole.to_edges(np.arange(3.0)).tolist() == [0, 1, 2]
    assert Bins(net, 1e4).n == 3 and Bins(net, 1e4).on  # one bin per edge, through the bins' lookups
    with pytest.raises(ValueError, match="bins_m"):
        Bins(net, -1.0)


def bin_histogram(bank: ParticleBank, i: int) -> np.ndarray:
    """Row i's pmf over the bins, by hand."""
    b = bank.bins
    out = np.zeros(b.n)
    for e, s, w in zip(bank.edge[i], bank.s[i], bank.w[i]):
        j = min(int(s // b.length[b.ptr[e]]), int(b.last[e]))
        out[b.ptr[e] + j] += w
    return out


def test_fused_bins_are_eq27_of_the_bin_pmfs_and_eq28_sets_each_bin():
    """Two UAVs exchange pmfs over 10 bins: each receiver's new histogram is eq. 13 / 27 of its own bin pmf and
    the float32 bin pmf it received (the closed form), bin by bin, and the returned pmfs are the new histograms."""
    net = make_net(3, [(0, 1), (1, 2), (2, 0)], lengths=[100.0, 60.0, 40.0])
    bins = Bins(net, 20.0)
    bank = ParticleBank(net, 2, 3000, max_speed_mps=1.0, rng=np.random.default_rng(3), bins=bins)
    rng = np.random.default_rng(4)
    bank.w[:] = rng.random((2, 3000)) ** 2
    bank.w[:] /= bank.w.sum(axis=1, keepdims=True)
    pmf = bank.histogram()
    assert pmf.shape == (2, 10)
    for i in range(2):
        np.testing.assert_allclose(pmf[i], bin_histogram(bank, i), atol=1e-12)
    np.testing.assert_allclose(bank.edge_pmf(pmf), [np.bincount(bank.edge[i], bank.w[i], 3) for i in range(2)],
                               atol=1e-12)
    before, payload = pmf.copy(), pmf.astype(np.float32)
    got = bank.fuse_inboxes(pmf, payload, np.array([[False, True], [True, False]]))
    assert got.tolist() == [True, True]
    for i, j in ((0, 1), (1, 0)):
        q = payload[j].astype(np.float64)
        closed = (np.sqrt(before[i]) + np.sqrt(q)) ** 2 / (2 + 2 * np.sum(np.sqrt(before[i] * q)))
        np.testing.assert_allclose(pmf[i], closed / closed.sum(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(bin_histogram(bank, i), pmf[i], atol=1e-12)


def test_mass_fused_into_an_empty_bin_gets_particles_inside_that_bin():
    """Receiver 0 has no particle in bin 2 of edge 0 (metres 40-60), its sender has mass only there: eq. 28 moves
    particles into that bin, each uniform within it, and the histogram follows the fused pmf."""
    net = make_net(3, [(0, 1), (1, 2), (2, 0)], lengths=[100.0, 60.0, 40.0])
    bank = ParticleBank(net, 2, 400, max_speed_mps=1.0, rng=np.random.default_rng(5), bins=Bins(net, 20.0))
    bank.edge[0], bank.s[0] = 1, np.linspace(0.0, 59.0, 400)  # UAV 0: all on edge 1
    bank.edge[1], bank.s[1] = 0, np.linspace(41.0, 59.0, 400)  # UAV 1: all in edge 0's third bin
    bank.w[:] = 1.0 / 400
    pmf = bank.histogram()
    assert pmf[1, 2] == pytest.approx(1.0) and pmf[0, 2] == 0.0
    delivered = np.array([[False, False], [True, False]])  # only 0 hears 1
    bank.fuse_inboxes(pmf, pmf.astype(np.float32), delivered)
    moved = bank.edge[0] == 0
    assert moved.sum() > 0
    assert np.all((bank.s[0, moved] >= 40.0) & (bank.s[0, moved] < 60.0))
    assert pmf[0, 2] == pytest.approx(0.5, abs=1e-6)  # eq. 13 of (0, 1) and (1, 0) on that bin: 1/2 each
    np.testing.assert_allclose(bin_histogram(bank, 0), pmf[0], atol=1e-12)


def run(extra):
    sc = cosim.load_scenario("scenarios/paper_sim_grid9.toml",
                             ["network.name=grid9", "agents.count=3", "comms.radius_frac=1.0", "sim.max_time_s=40"]
                             + extra)
    with cosim.Simulation(sc, 2) as sim:
        s = sim.run()
        state = {"pmf": sim.state.pmf.copy(), "bin_pmf": sim.state.bin_pmf.copy(),
                 "xy": sim.state.uav_xyz.copy()}
    for k in ("timing", "scenario", "config", "scenario_hash"):
        s.pop(k, None)
    return s, state


@pytest.mark.parametrize("fusion", ["hellinger", "geometric"])
def test_bins_at_least_the_longest_edge_reproduce_whole_edges(fusion):
    """grid9's edges are 60.35–60.55 m: bins of 61 m (one per edge, through the bins' lookups) give the trial of
    bins_m = 0 bit for bit; bins of 21 m give another trial, with three bins per edge and the same edge pmf."""
    whole, w_state = run([f"comms.fusion={fusion}"])
    one, o_state = run([f"comms.fusion={fusion}", "comms.bins_m=61"])
    assert one == whole
    np.testing.assert_array_equal(o_state["pmf"], w_state["pmf"])
    np.testing.assert_array_equal(o_state["xy"], w_state["xy"])
    fine, f_state = run([f"comms.fusion={fusion}", "comms.bins_m=21"])
    assert f_state["bin_pmf"].shape[1] == 3 * w_state["bin_pmf"].shape[1]
    assert f_state["pmf"].shape == w_state["pmf"].shape
    U = f_state["pmf"].shape[0]
    np.testing.assert_allclose(f_state["bin_pmf"].reshape(U, -1, 3).sum(axis=2), f_state["pmf"], atol=1e-12)
    assert fine != whole
    bytes_per_msg = lambda s: sum(a["bytes_sent"] for a in s["agents"]) / sum(a["messages_sent"] for a in s["agents"])  # noqa: E731
    assert bytes_per_msg(fine) > bytes_per_msg(whole)  # 8 bytes per non-zero bin


def test_a_bad_bins_m_is_a_user_error_naming_the_key():
    for value in ("-1", "nan", "inf"):
        with pytest.raises(cosim.UserError, match="comms.bins_m"):
            cosim.load_scenario(None, [f"comms.bins_m={value}"])
