"""Fusion (eq. 10-13, 27) and the convergence of pairwise fusion (Proposition 3)."""

import numpy as np
import pytest

from cosim.belief.fusion import disagreement, entropy, fuse, g_cost, hellinger, hellinger2


def random_pmf(rng, n, zeros=0.0):
    p = rng.random(n) ** 3
    if zeros:
        p[rng.random(n) < zeros] = 0.0
        if p.sum() == 0:
            p[0] = 1.0
    return p / p.sum()


@pytest.mark.parametrize("seed", range(10))
def test_fuse_matches_eq13(seed):
    rng = np.random.default_rng(seed)
    p, q = random_pmf(rng, 50), random_pmf(rng, 50)
    expected = (np.sqrt(p) + np.sqrt(q)) ** 2 / (2 + 2 * np.sum(np.sqrt(p * q)))
    np.testing.assert_allclose(fuse(p, q), expected, rtol=1e-12, atol=1e-15)
    assert fuse(p, q).sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_fuse_minimises_g(seed):
    """No random pmf r does better than r* on g(p, q, r) (eq. 10); r* is within Prop. 2's bound."""
    rng = np.random.default_rng(100 + seed)
    p, q = random_pmf(rng, 20, zeros=0.2), random_pmf(rng, 20, zeros=0.2)
    r_star = fuse(p, q)
    best = g_cost(p, q, r_star)
    for _ in range(2000):
        r = random_pmf(rng, 20, zeros=0.3 * rng.random())
        assert g_cost(p, q, r) >= best - 1e-12
    # small perturbations around r* do not help either (local optimality)
    for _ in range(200):
        r = np.clip(r_star + rng.normal(0, 1e-3, 20), 0, None)
        r /= r.sum()
        assert g_cost(p, q, r) >= best - 1e-12
    assert 0.0 <= best <= 2 - np.sqrt(2) + 1e-12


def test_prop2_bound_is_tight_for_disjoint_pmfs():
    p = np.array([1.0, 0, 0, 0])
    q = np.array([0, 0, 1.0, 0])
    r = fuse(p, q)
    np.testing.assert_allclose(r, [0.5, 0, 0.5, 0])
    assert g_cost(p, q, r) == pytest.approx(2 - np.sqrt(2))


def test_zero_bins():
    p = np.array([0.5, 0.5, 0.0, 0.0])
    q = np.array([0.0, 0.5, 0.5, 0.0])
    r = fuse(p, q)
    assert r[3] == 0.0 and r[0] > 0 and r[2] > 0
    assert np.all(np.isfinite(r)) and r.sum() == pytest.approx(1.0)
    assert fuse(p, p) == pytest.approx(p)  # idempotent
    assert np.all(fuse(np.zeros(3), np.zeros(3)) == 0)


def test_hellinger_properties():
    rng = np.random.default_rng(7)
    p, q = random_pmf(rng, 30), random_pmf(rng, 30)
    h8 = np.sqrt(0.5 * np.sum((np.sqrt(p) - np.sqrt(q)) ** 2))  # eq. 8
    assert hellinger(p, q) == pytest.approx(h8)
    assert hellinger2(p, q) == pytest.approx(h8 ** 2)
    assert hellinger(p, p) == pytest.approx(0.0, abs=1e-7)
    assert hellinger(np.array([1.0, 0]), np.array([0, 1.0])) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(4))
def test_pairwise_fusion_drives_disagreement_to_zero(seed):
    """Proposition 3: repeated pairwise fusion over a connected comm graph drives Δ(k) to 0."""
    rng = np.random.default_rng(seed)
    U, E = 6, 40
    pmfs = np.array([random_pmf(rng, E, zeros=0.3) for _ in range(U)])
    edges = [(i, i + 1) for i in range(U - 1)]  # a path graph: connected, far from complete
    deltas = [disagreement(pmfs)]
    for _ in range(200):
        i, j = edges[rng.integers(len(edges))]
        r = fuse(pmfs[i], pmfs[j])
        pmfs[i] = r
        pmfs[j] = r
        deltas.append(disagreement(pmfs))
    assert deltas[0] > 1.0
    assert deltas[-1] < 1e-3 * deltas[0]
    brute = sum(hellinger2(pmfs[a], pmfs[b]) for a in range(U) for b in range(U))
    assert disagreement(pmfs) == pytest.approx(brute, abs=1e-9)


def test_entropy():
    assert entropy(np.array([[0.5, 0.5, 0.0]]))[0] == pytest.approx(np.log(2))
    assert entropy(np.array([[1.0, 0.0]]))[0] == pytest.approx(0.0)


@pytest.mark.parametrize("seed", range(4))
def test_fuse_all_minimises_the_sum_of_squared_hellinger(seed):
    from cosim.belief.fusion import fuse_all

    rng = np.random.default_rng(50 + seed)
    ps = [random_pmf(rng, 15, zeros=0.2) for _ in range(4)]
    r = fuse_all(ps)
    np.testing.assert_allclose(fuse_all(ps[:2]), fuse(ps[0], ps[1]), atol=1e-12)  # two pmfs: eq. 13
    best = sum(hellinger2(p, r) for p in ps)
    for _ in range(1000):
        q = random_pmf(rng, 15, zeros=0.3 * rng.random())
        assert sum(hellinger2(p, q) for p in ps) >= best - 1e-12
    # order does not matter, unlike folding eq. 13 message by message
    np.testing.assert_allclose(fuse_all(ps[::-1]), r, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_fuse_inboxes_folds_eq13_in_sender_order(seed):
    """Receiver 0 folds eq. 27 over senders 1, 2, 3 in that order: a fold, not a symmetric mean."""
    from cosim.belief.fusion import fuse_inboxes

    rng = np.random.default_rng(seed)
    pmfs = rng.random((4, 50)) * (rng.random((4, 50)) < 0.6)
    pmfs /= pmfs.sum(axis=1, keepdims=True)
    payload = pmfs.astype(np.float32)
    delivered = np.zeros((4, 4), dtype=bool)
    delivered[1:, 0] = True
    ref = pmfs[0]
    for j in (1, 2, 3):
        ref = fuse(ref, payload[j].astype(float))
    fused, got = fuse_inboxes(pmfs, payload, delivered)
    np.testing.assert_allclose(fused[0], ref, rtol=1e-12, atol=1e-15)
    assert got.tolist() == [True, False, False, False]
    swapped = [0, 3, 2, 1]  # the same messages with the sender ids reversed: another fold order
    fused2, _ = fuse_inboxes(pmfs[swapped], payload[swapped], delivered)
    assert not np.allclose(fused2[0], ref)
    zero, _ = fuse_inboxes(np.zeros((2, 4)), np.zeros((2, 4), np.float32), ~np.eye(2, dtype=bool))
    np.testing.assert_array_equal(zero, np.zeros((2, 4)))  # all-zero pmfs stay all zero


@pytest.mark.parametrize("joint", [False, True])
def test_fuse_inboxes_equals_fusing_each_receivers_messages(joint):
    """The run loop's one-pass fusion equals eq. 27 folded per receiver (or fuse_all), message by message."""
    from cosim.agents.radio import Radio
    from cosim.belief.fusion import fuse_all, fuse_inboxes

    rng = np.random.default_rng(7)
    U, E = 5, 30
    pmfs = rng.random((U, E)) * (rng.random((U, E)) < 0.6)
    pmfs /= pmfs.sum(axis=1, keepdims=True)
    xyz = np.c_[rng.random((U, 2)) * 300, np.full(U, 40.0)]
    radio = Radio(U, 150.0, 0.3, np.random.default_rng(1))
    inbox = radio.exchange(xyz, pmfs)
    delivered, payload = Radio(U, 150.0, 0.3, np.random.default_rng(1)).deliver(xyz, pmfs)
    fused, got = fuse_inboxes(pmfs, payload, delivered, joint=joint)
    assert got.any() and not got.all()  # some receivers got messages, some did not
    for i, msgs in enumerate(inbox):
        assert got[i] == bool(msgs)
        assert [m.sender for m in msgs] == list(np.flatnonzero(delivered[:, i]))
        if not msgs:
            np.testing.assert_array_equal(fused[i], pmfs[i])
            continue
        if joint:
            ref = fuse_all([pmfs[i]] + [m.dense(E) for m in msgs])
        else:
            ref = pmfs[i]
            for m in msgs:
                ref = fuse(ref, m.dense(E))
        np.testing.assert_allclose(fused[i], ref, rtol=1e-12, atol=1e-15)
    d = np.hypot(xyz[:, None, 0] - xyz[None, :, 0], xyz[:, None, 1] - xyz[None, :, 1])
    in_reach = (d <= 150.0) & ~np.eye(U, dtype=bool)
    np.testing.assert_array_equal(radio.messages_sent, in_reach.sum(axis=1))  # attempts, lost or not
    np.testing.assert_array_equal(radio.received, [len(m) for m in inbox])
    assert radio.received.sum() < radio.messages_sent.sum()  # some were lost


def test_grouped_joint_and_geometric_pools_equal_the_per_receiver_sums():
    """The O(U E) shared sums (receivers with the same closed inbox) give every receiver the pool of its
    own inbox, summed message by message (joint: the compiled per-receiver kernel; geometric: the matrix
    product), to rounding — for full, partial and no comms."""
    from cosim.belief.fusion import _fuse_inboxes, fuse_inboxes
    from cosim.belief.rules import geometric_pool

    from cosim.belief.fusion import SHARED_SUMS_MIN_UAVS

    rng = np.random.default_rng(8)
    U, E = SHARED_SUMS_MIN_UAVS + 1, 40  # a team large enough for the grouped sums
    for density in (1.0, 0.5, 0.2, 0.0):
        p = rng.random((U, E)) ** 3
        p[:, rng.random(E) < 0.2] = 0.0  # bins empty for everyone
        p /= p.sum(axis=1, keepdims=True)
        q = p.astype(np.float32)
        d = rng.random((U, U)) < density
        np.fill_diagonal(d, False)
        got, gg = fuse_inboxes(p, q, d, joint=True)
        want = np.empty_like(p)
        sq = np.where(d.any(axis=1)[:, None], np.sqrt(q.astype(np.float64)), 0.0)
        wg = _fuse_inboxes(p, sq, d, True, want)
        assert (gg == wg).all() and np.allclose(got, want, rtol=1e-12, atol=1e-15)
        prior = np.full(E, 1.0 / E)
        geo = geometric_pool(p, q, d, 1e-3, prior)
        lo = np.log(0.999 * p + 1e-3 * prior)
        lr = np.log(0.999 * q.astype(np.float64) + 1e-3 * prior)
        acc = lo + d.T.astype(float) @ lr
        n = 1.0 + d.sum(axis=0)
        ref = p.copy()
        for i in np.flatnonzero(d.any(axis=0)):
            a = acc[i] / n[i]
            r = np.exp(a - a.max())
            ref[i] = r / r.sum()
        assert np.allclose(geo, ref, rtol=1e-10, atol=1e-15)


def test_a_trial_is_the_same_on_one_thread_and_on_two(monkeypatch):
    """The row-parallel kernels (the camera frame, each row with its own generator; the sequential fold,
    reweighting and relocation after fusion, also drawing from the row's own generator) touch only their own
    row: a trial's summary does not depend on COSIM_THREADS, for a 3-UAV team and for 9-UAV teams (which
    also use the shared sums of hellinger_joint)."""
    import numba

    import cosim
    from cosim.belief.particles import parallel_rows

    for count, rule in ((9, "hellinger"), (9, "hellinger_joint"), (3, "hellinger")):
        sc = cosim.load_scenario(None, [f"agents.count={count}", "comms.radius_frac=1.0", f"comms.fusion={rule}",
                                        "sim.max_time_s=25"])
        out = []
        for n in ("1", "2"):
            monkeypatch.setenv("COSIM_THREADS", n)
            s = cosim.run_trial(sc, 3)
            assert numba.get_num_threads() == int(n)
            assert parallel_rows(count) == (n == "2")
            out.append({k: v for k, v in s.items() if k != "timing"})
        assert out[0] == out[1]
        assert sum(a["fusions"] for a in out[0]["agents"]) > 50  # fusion (the parallel part) did run


def test_disk_radio_delivers_the_pairs_in_range_and_counts_every_byte():
    """The disk radio without loss (one compiled pass): the pairs within the radius (in_range), each sender's
    pmf as float32, and per receiver in range one message of 32 header bytes plus 8 per non-zero bin, or the
    counts and payload a rule declares; nothing is counted when no pair is in range."""
    from cosim.agents.radio import HEADER_BYTES, Radio, in_range

    rng = np.random.default_rng(4)
    for U in (1, 2, 5, 9):
        xyz = np.column_stack([rng.uniform(0, 400, (U, 2)), np.full(U, 40.0)])
        pmfs = rng.random((U, 30)) * (rng.random((U, 30)) < 0.5)
        radio = Radio(U, 150.0, 0.0, np.random.default_rng(0))
        delivered, payload = radio.deliver(xyz, pmfs)
        reach = in_range(xyz[:, :2], 150.0)
        np.testing.assert_array_equal(delivered, reach)
        np.testing.assert_array_equal(payload, pmfs.astype(np.float32))
        fan = reach.sum(axis=1)
        np.testing.assert_array_equal(radio.messages_sent, fan)
        np.testing.assert_array_equal(radio.bytes_sent, fan * (HEADER_BYTES + 8 * np.count_nonzero(pmfs, axis=1)))
        np.testing.assert_array_equal(radio.received, reach.sum(axis=0))
        assert not radio.messages_lost.any()
        counts, nbytes = np.arange(U) + 1, np.full(U, 100)
        radio.deliver(xyz, pmfs, counts, nbytes)
        np.testing.assert_array_equal(radio.messages_sent, fan * (1 + counts))
        np.testing.assert_array_equal(radio.bytes_sent, fan * (2 * HEADER_BYTES + 8 * np.count_nonzero(pmfs, axis=1)
                                                               + 100))
    far = Radio(3, 10.0, 0.0, np.random.default_rng(0))
    d, _ = far.deliver(np.array([[0.0, 0, 40], [100, 0, 40], [0, 100, 40]]), np.ones((3, 4)))
    assert not d.any() and not far.bytes_sent.any() and not far.messages_sent.any()
    off = Radio(2, 0.0, 0.0, np.random.default_rng(0))
    assert not off.deliver(np.zeros((2, 3)), np.ones((2, 4)))[0].any()  # radius 0: no radio, even at one point
