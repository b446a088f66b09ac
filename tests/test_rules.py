"""Fusion rules (comms.fusion): their maths against closed forms, measurements == centralised on a replayed
log of camera frames, and every rule in whole trials and in a sweep."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.agents.camera import likelihood_factors
from cosim.belief.fusion import fuse
from cosim.belief.particles import ParticleBank
from cosim.belief.rules import (FUSION_RULES, CameraFrame, Centralized, FusionContext, Measurements, Messages,
                                geometric_pool)
from cosim.engine.state import readonly

REPO = Path(__file__).resolve().parents[1]
RULES = ("hellinger", "hellinger_joint", "geometric", "channel", "measurements", "centralized", "none")


def test_every_rule_is_registered():
    assert list(FUSION_RULES.names()) == list(RULES)


def test_geometric_pool_is_the_normalised_geometric_mean_of_the_floored_pmfs():
    p = np.array([0.5, 0.3, 0.2, 0.0])
    q = np.array([0.2, 0.2, 0.0, 0.6])
    s = np.array([0.1, 0.6, 0.2, 0.1])
    prior = np.full(4, 0.25)
    floor = 1e-3
    tilde = lambda x: (1 - floor) * x + floor * prior  # noqa: E731
    own = np.stack([p, q, s])
    # receiver 0 hears 1 and 2; receiver 1 hears 0; receiver 2 hears nobody
    delivered = np.array([[False, True, False], [True, False, False], [True, False, False]])
    r = geometric_pool(own, own.astype(np.float32), delivered, floor, prior)
    want0 = (tilde(p) * tilde(q) * tilde(s)) ** (1 / 3)
    want1 = np.sqrt(tilde(q) * tilde(p))
    np.testing.assert_allclose(r[0], want0 / want0.sum(), rtol=1e-6)
    np.testing.assert_allclose(r[1], want1 / want1.sum(), rtol=1e-6)
    np.testing.assert_array_equal(r[2], s)  # got nothing: its own pmf
    # negative evidence is kept: q cleared bin 2, so the pool keeps it low; eq. 13 keeps a quarter of p's mass
    assert r[1][2] < fuse(p, q)[2] / 4


def _bank(net, U, seed=0):
    bank = ParticleBank(net, U, 800, max_speed_mps=8.0, refresh_prob=0.0, resample_threshold=0.0,
                        rng=np.random.default_rng(seed))
    bank.edge[:] = bank.edge[0]
    bank.s[:] = bank.s[0]
    bank.v[:] = bank.v[0]
    bank.w[:] = bank.w[0]
    return bank


def _footprint_mass(net, pmf, box):
    mid = net.positions_exact(np.arange(net.n_edges), net.length / 2.0)
    inside = (mid[:, 0] >= box[0]) & (mid[:, 0] <= box[2]) & (mid[:, 1] >= box[1]) & (mid[:, 1] <= box[3])
    return pmf[..., inside].sum(axis=-1)


@pytest.mark.parametrize("mode", ["channel", "fold"])
def test_the_channel_rule_counts_a_look_once_however_often_it_is_exchanged(lab_net, mode):
    """UAV 0 looks at half the city and sees nothing; UAV 1 has seen nothing. With the channel rule, one exchange
    gives UAV 1 UAV 0's posterior, and four more exchanges (no new evidence) change neither belief: the look is
    counted once. The paper's rule (the sequential Hellinger fold) as the control: UAV 1 gets a compromise and UAV 0
    is pulled back towards the prior by what it hears (rumour), so the look's weight shrinks."""
    from cosim.belief.frames import CHANNEL

    bank = ParticleBank(lab_net, 2, 40_000, max_speed_mps=8.0, refresh_prob=0.0, resample_threshold=0.0,
                        rng=np.random.default_rng(5), channels=True)
    x0, y0, x1, y1 = lab_net.bbox
    box = (x0 - 1.0, y0 - 1.0, (x0 + x1) / 2.0, y1 + 1.0)
    cx, cy = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    lk = likelihood_factors(np.array([0, 0]), 0.01, 0.05)
    bank.observe_items([0], (lk[0][:1], lk[1][:1]), np.array([[cx, cy]]), np.zeros(1),
                       np.array([(box[2] - box[0]) / 2.0]), np.array([(box[3] - box[1]) / 2.0]))
    pmf = bank.histogram()
    posterior, prior = _footprint_mass(lab_net, pmf, box)
    assert posterior < 0.5 * prior  # the look took mass out of the footprint
    both = np.array([[False, True], [True, False]])
    masses = []
    for _ in range(5):
        bank.fuse_inboxes(pmf, pmf.astype(np.float32), both, mode=CHANNEL if mode == "channel" else None)
        masses.append(_footprint_mass(lab_net, pmf, box))
    masses = np.array(masses)
    if mode == "channel":
        np.testing.assert_allclose(masses, posterior, atol=0.02)
    else:
        assert masses[0, 1] > posterior + 0.05 and masses[-1, 0] > posterior + 0.05


def _news_reference(bank, j, i):
    """j's news for i in numpy: log Σ_{k in e} w_k − log Σ_{k in e} w_k e^{−λ_k} per cell, 0 where j has no mass."""
    cell = bank.bins.of(bank.edge[j], bank.s[j])
    w, lam = bank.w[j], bank.lacc[j, i]
    top = (-lam[w > 0]).max()
    num = np.bincount(cell, weights=w, minlength=bank.n_bins)
    den = np.bincount(cell, weights=w * np.exp(-lam - top), minlength=bank.n_bins)
    out = np.zeros(bank.n_bins)
    has = num > 0
    out[has] = np.log(num[has]) - np.log(den[has]) - top
    return out


def test_the_channel_news_are_the_likelihood_ratio_of_what_the_sender_learnt(lab_net):
    """A sender's news for each team mate (``channel_out``) against numpy's sum over every particle: after frames and
    exchanges at partial comms (links that differ), summed over the particles with a factor alone when every |λ|
    is small, with exactly 0 on the other cells, and over every particle when a link's λ grew large (a link that
    missed many exchanges)."""
    from cosim.belief.channel import SPARSE_LOG_MAX, channel_out
    from cosim.belief.frames import CHANNEL
    from cosim.belief.structs import row_cells

    U, N = 3, 3000
    rng = np.random.default_rng(11)
    bank = ParticleBank(lab_net, U, N, max_speed_mps=8.0, refresh_prob=0.0, rng=np.random.default_rng(3), channels=True)
    x0, y0, x1, y1 = lab_net.bbox
    B = bank.n_bins

    def news():
        ratio = np.zeros((U, U, B))
        for j in range(U):
            cell = row_cells(bank.arrays, j, np.empty(N, dtype=bank.edge.dtype))
            channel_out(j, bank.arrays, ratio, cell, np.empty(B), np.empty(B), np.empty(0))
        return ratio

    checked = {"sparse": 0, "dense": 0}
    for f in range(12):
        xy = np.column_stack([rng.uniform(x0, x1, U), rng.uniform(y0, y1, U)])
        z = (rng.random(U) < 0.3).astype(np.int8)
        pmf = np.ascontiguousarray(bank.frame(0.25, likelihood_factors(z, 0.01, 0.05), xy, rng.uniform(-3, 3, U),
                                              np.full(U, 30.0), np.full(U, 25.0)), dtype=np.float64)
        if f == 9:  # link 0 -> 1 as if it had missed a dozen exchanges with looks in them
            bank.lacc[0, 1, : N // 2] += 2.5 * SPARSE_LOG_MAX
        ratio = news()
        for j in range(U):
            for i in range(U):
                if i == j:
                    continue
                lam = bank.lacc[j, i][bank.w[j] > 0]
                np.testing.assert_allclose(ratio[j, i], _news_reference(bank, j, i), rtol=0, atol=1e-9)
                if np.abs(lam).max() <= SPARSE_LOG_MAX:
                    checked["sparse"] += 1
                    cell = bank.bins.of(bank.edge[j], bank.s[j])
                    quiet = ~np.isin(np.arange(B), cell[(bank.lacc[j, i] != 0) & (bank.w[j] > 0)])
                    assert np.all(ratio[j, i][quiet] == 0.0)  # a cell no look reached since: no news at all
                else:
                    checked["dense"] += 1
        delivered = rng.random((U, U)) < 0.5
        np.fill_diagonal(delivered, False)
        bank.fuse_inboxes(pmf, pmf.astype(np.float32), delivered, mode=CHANNEL)
    assert checked["sparse"] > 20 and checked["dense"] >= 1


def test_measurements_under_full_comms_match_the_centralised_update_on_a_replayed_log(lab_net):
    """Identical particle sets, a fixed log of camera frames, no predict or resample between frames: each
    UAV's filter after its own frame and its team mates' relayed frames has the team filter's pmf."""
    U, K, period = 3, 12, 0.25
    rng = np.random.default_rng(42)
    bank = _bank(lab_net, U)
    meas, cent = Measurements(cosim.load_scenario(None)), Centralized(cosim.load_scenario(None))
    meas.setup(FusionContext(lab_net, U, np.random.default_rng(1), bank, period))
    cent.setup(FusionContext(lab_net, U, np.random.default_rng(2), bank, period))
    team = cent.team
    team.edge[:], team.s[:], team.v[:], team.w[:] = bank.edge[:1], bank.s[:1], bank.v[:1], bank.w[:1]
    x0, y0, x1, y1 = lab_net.bbox
    pmf = bank.histogram()
    every = np.ones((U, U), dtype=bool) & ~np.eye(U, dtype=bool)
    for k in range(K):
        t = (k + 1) * period
        cent.t = t  # the replay has no prediction: the team filter is at the frame's time already
        z = (rng.random(U) < 0.3).astype(np.int8)
        lk = likelihood_factors(z, 0.02, 0.2)
        xy = np.column_stack([rng.uniform(x0, x1, U), rng.uniform(y0, y1, U)])
        fr = CameraFrame(t, readonly(z), readonly(xy), readonly(rng.uniform(0, 6.3, U)), readonly(np.full(U, 12.0)),
                         readonly(np.full(U, 9.0)), readonly(lk[0]), readonly(lk[1]))
        bank.observe(lk, fr.xy, fr.yaw, fr.half_along, fr.half_across)  # each UAV's own filter, its own frame
        pmf[:] = bank.histogram()
        meas.outgoing(pmf, (fr,))
        msgs = Messages(t, readonly(every), readonly(pmf.astype(np.float32)), readonly(np.zeros((U, 3))), (fr,))
        applied = meas.fuse(bank, pmf, msgs)
        assert applied.tolist() == [U - 1] * U  # every team mate's frame, once
        scratch = _bank(lab_net, U)  # the centralised rule also reweights the UAVs' filters: not compared here
        cent.fuse(scratch, scratch.histogram(), msgs)
        want = team.histogram_one(0)
        for i in range(U):
            np.testing.assert_allclose(pmf[i], want, rtol=0, atol=1e-9)
            np.testing.assert_allclose(bank.histogram_one(i), want, rtol=0, atol=1e-9)
    assert np.abs(want - bank.histogram_one(0)).max() < 1e-9 and want.max() > 2.0 / lab_net.n_edges


def test_measurements_relay_frames_across_a_chain_up_to_the_hop_limit(lab_net):
    """A — B — C in a line (A and C out of range): A's frame reaches C through B's relay one comms tick later,
    and with relay_hops = 0 never."""
    U, period = 3, 0.25
    chain = np.array([[False, True, False], [True, False, True], [False, True, False]])
    for hops, reaches in ((1, True), (0, False)):
        sc = cosim.load_scenario(None, ["comms.fusion=measurements", f"comms.relay_hops={hops}"])
        assert sc.comms.settings.relay_hops == hops
        bank = _bank(lab_net, U)
        rule = Measurements(sc)
        rule.setup(FusionContext(lab_net, U, np.random.default_rng(1), bank, period, settings=sc.comms.settings))
        pmf = bank.histogram()
        z = np.array([1, 0, 0], dtype=np.int8)
        lk = likelihood_factors(z, 0.02, 0.2)
        fr = CameraFrame(period, readonly(z), readonly(np.zeros((U, 2))), readonly(np.zeros(U)), readonly(np.full(U, 9.0)),
                         readonly(np.full(U, 9.0)), readonly(lk[0]), readonly(lk[1]))
        n1, b1 = rule.outgoing(pmf, (fr,))
        a1 = rule.fuse(bank, pmf, Messages(period, readonly(chain), readonly(pmf.astype(np.float32)),
                                           readonly(np.zeros((U, 3))), (fr,)))
        n2, b2 = rule.outgoing(pmf, ())
        a2 = rule.fuse(bank, pmf, Messages(2 * period, readonly(chain), readonly(pmf.astype(np.float32)),
                                           readonly(np.zeros((U, 3))), ()))
        assert n1.tolist() == [1, 1, 1] and b1.tolist() == [40, 40, 40]
        assert a1.tolist() == [1, 2, 1]  # B hears A's and C's frames, A and C hear B's
        assert n2.tolist() == ([1, 2, 1] if reaches else [0, 0, 0])  # B relays A's and C's, A and C relay B's
        assert a2.tolist() == ([1, 0, 1] if reaches else [0, 0, 0])  # C gets A's frame, A gets C's


@pytest.fixture(scope="module")
def team_trials():
    out = {}
    with cosim.Runner() as runner:
        for rule in RULES:
            sc = cosim.load_scenario(None, ["sim.max_time_s=20", "agents.count=3", "comms.radius_frac=1.0",
                                            "camera.enabled=true", f"comms.fusion={rule}"])
            out[rule] = cosim.run_trial(sc, 9, runner=runner)
    return out


@pytest.mark.parametrize("rule", RULES)
def test_every_rule_runs_a_trial_and_counts_its_traffic(rule, team_trials):
    s = team_trials[rule]
    assert s["status"] in ("captured", "censored"), s["error"]
    ticks = int(round(s["sim_time_s"] * 4))  # comms at 4 Hz
    for a in s["agents"]:
        assert a["messages_sent"] >= 2 * (ticks - 1)  # two team mates in range at every tick
        if rule in ("none", "centralized"):  # poses only: the 32-byte header
            assert a["bytes_sent"] == 32 * a["messages_sent"]
        if rule == "none":
            assert a["fusions"] == 0
        elif rule == "centralized":
            assert a["fusions"] == ticks  # one team update per comms tick, radio or not
        elif rule == "measurements":
            assert a["fusions"] >= 2 * (ticks - 1)  # each team mate's frame of every period
            assert a["bytes_sent"] >= 32 * a["messages_sent"]
        else:
            assert a["fusions"] == 2 * ticks and a["bytes_sent"] > 32 * a["messages_sent"]


def test_every_rule_in_a_sweep(tmp_path):
    f = tmp_path / "rules.toml"
    f.write_text('trials = 1\nseed = 3\n[set]\n"sim.max_time_s" = 10.0\n"comms.radius_frac" = 1.0\n' +
                 "".join(f'[configs.{r}]\n"comms.fusion" = "{r}"\n' for r in RULES))
    db = tmp_path / "r.db"
    subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(f), "--db", str(db), "--workers", "2",
                    "--quiet"], check=True, timeout=300)
    rows = dict(sqlite3.connect(db).execute("SELECT config, status FROM trials").fetchall())
    assert sorted(rows) == sorted(RULES) and set(rows.values()) <= {"captured", "censored"}


def test_frames_are_not_kept_when_no_filter_runs():
    """A frame-exchanging rule with a planner that uses no belief: the engine keeps no frames (no growth)."""
    sc = cosim.load_scenario(None, ["sim.max_time_s=30", "planner.kind=random", "comms.fusion=measurements"])
    with cosim.Simulation(sc, 2) as sim:
        while sim.step(37):
            assert len(sim.frames) <= 1
