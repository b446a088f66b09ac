"""Particle filters over the road graph (predict, correct, resample, fuse)."""

import numpy as np
import pytest

from cosim.belief.particles import ParticleBank
from cosim.belief.fusion import fuse
from cosim.agents.camera import Cameras, in_footprint, likelihood_factors


def make_bank(net, U=3, N=4000, seed=0, **kw):
    kw.setdefault("max_speed_mps", 8.0)
    return ParticleBank(net, U, N, rng=np.random.default_rng(seed), **kw)


def assert_on_graph(bank, net):
    assert bank.edge.min() >= 0 and bank.edge.max() < net.n_edges
    assert (bank.s >= 0).all() and (bank.s <= net.length[bank.edge] + 1e-9).all()
    assert (bank.v >= 0).all() and (bank.v <= bank.vmax + 1e-12).all()
    np.testing.assert_allclose(bank.w.sum(axis=1), 1.0, rtol=1e-12)
    assert np.isfinite(bank.w).all()


def test_prior_is_uniform_over_length(lab_net):
    bank = make_bank(lab_net, U=1, N=200_000)
    pmf = bank.histogram()[0]
    expected = lab_net.length / lab_net.length.sum()
    assert np.abs(pmf - expected).max() < 0.003


def test_camera_off_mass_spreads_and_stays_on_graph(lab_net):
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    net = lab_net
    bank = make_bank(net, U=2, N=4000, refresh_prob=0.0)
    bank.edge[:] = 0
    bank.s[:] = 0.0
    # road distance from the start point (edge 0, s = 0) to the start of every edge, along successor chains
    rows = np.repeat(np.arange(net.n_edges), np.diff(net.succ_ptr))
    g = csr_matrix((net.length[rows] + 1e-12, (rows, net.succ)), shape=(net.n_edges, net.n_edges))
    to_start = dijkstra(g, indices=0)
    for k in range(1, 201):
        bank.predict(0.25)
        assert_on_graph(bank, net)
        if k <= 12:  # every particle is within road distance v_max t of where it started (and so, reachable)
            travelled = to_start[bank.edge] + bank.s
            assert np.isfinite(travelled).all()
            assert travelled.max() <= bank.vmax * 0.25 * k + 1e-6
            if k == 12:
                assert travelled.max() > 0.5 * bank.vmax * 0.25 * k  # some went far: the bound is not vacuous
    pmf = bank.histogram()
    assert pmf.sum(axis=1) == pytest.approx([1.0, 1.0])
    assert pmf[0, 0] < 0.2  # it left the start edge
    assert (pmf[0] > 0).sum() > 20  # and spread over many edges


def test_successor_moves_follow_the_graph(lab_net):
    """One predict step long enough to cross one junction lands on a successor of the start edge."""
    bank = make_bank(lab_net, U=1, N=5000, speed_noise_mps=0.0, refresh_prob=0.0)
    e0 = 0
    bank.edge[:] = e0
    bank.s[:] = lab_net.length[e0] - 1.0
    bank.v[:] = 4.0
    bank.predict(1.0)  # 4 m: 1 m to the junction, 3 m onto the next edge
    assert set(np.unique(bank.edge)) <= set(lab_net.successors(e0).tolist())
    np.testing.assert_allclose(bank.s, 3.0)
    # the choice among successors is uniform
    counts = np.bincount(bank.edge[0], minlength=lab_net.n_edges)[lab_net.successors(e0)]
    assert counts.min() > 0.8 * 5000 / len(counts)


def test_detection_raises_mass_on_target_edge(lab_net):
    bank = make_bank(lab_net, U=1, N=4000)
    cam = Cameras(0.0247, 0.2304, (64, 50), np.random.default_rng(1))
    e = 12
    target = lab_net.positions(np.array([e]), np.array([lab_net.length[e] / 2]))
    uav_xy = target.copy()
    yaw = np.array([0.0])
    alt = np.array([20.0])
    before = bank.histogram()[0, e]
    inside = in_footprint(bank.positions(), uav_xy, yaw, alt, (64, 50))
    bank.update(cam.likelihood(np.array([1]), inside))
    after = bank.histogram()[0, e]
    assert after > 5 * before
    assert_on_graph(bank, lab_net)


def test_resampling_keeps_n_and_weight_sum(lab_net):
    bank = make_bank(lab_net, U=3, N=1000)
    w = np.random.default_rng(5).random((3, 1000)) ** 20
    bank.w = w / w.sum(axis=1, keepdims=True)
    hist_before = bank.histogram()
    need = bank.resample_if_needed()
    assert need.all()
    assert bank.edge.shape == (3, 1000) and bank.w.shape == (3, 1000)
    np.testing.assert_allclose(bank.w, 1.0 / 1000)
    # systematic resampling keeps each edge's mass to within a few 1/N (an edge's particles are
    # spread over a few index runs, each off by < 1/N)
    assert np.abs(bank.histogram() - hist_before).max() <= 4.0 / 1000
    assert_on_graph(bank, lab_net)


def test_resampling_is_unbiased(lab_net):
    bank = make_bank(lab_net, U=1, N=500, seed=9)
    w = np.random.default_rng(6).random((1, 500)) ** 10
    w /= w.sum()
    edge, s, v = bank.edge.copy(), bank.s.copy(), bank.v.copy()
    target = np.bincount(edge[0], weights=w[0], minlength=lab_net.n_edges)
    acc = np.zeros(lab_net.n_edges)
    reps = 400
    for _ in range(reps):
        bank.edge[:], bank.s[:], bank.v[:], bank.w[:] = edge, s, v, w
        bank.resample_if_needed()
        acc += bank.histogram()[0]
    assert np.abs(acc / reps - target).max() < 0.004


def test_no_resampling_when_weights_even(lab_net):
    bank = make_bank(lab_net, U=2, N=500)
    edges = bank.edge.copy()
    assert not bank.resample_if_needed().any()
    assert (bank.edge == edges).all()


def test_weight_collapse_recovers(lab_net):
    """α = 0 and a detection where no particle is: every weight is zero -> documented re-seed."""
    bank = make_bank(lab_net, U=1, N=1000)
    cam = Cameras(0.0, 0.1, (64, 50), np.random.default_rng(0))
    inside = np.zeros((1, 1000), dtype=bool)
    bank.update(cam.likelihood(np.array([1]), inside))
    assert bank.collapses[0] == 1
    assert_on_graph(bank, lab_net)


def test_apply_pmf_matches_fused_pmf_including_empty_edges(lab_net):
    """After eq. 28 the histogram equals the fused pmf, even on edges where the UAV had no particle."""
    bank = make_bank(lab_net, U=2, N=4000)
    bank.edge[0] = np.where(bank.edge[0] < 40, bank.edge[0], 0)  # UAV 0: nothing on edges >= 40
    bank.w[0] = 1.0 / 4000
    own = bank.histogram_one(0)
    other = bank.histogram_one(1)
    fused = fuse(own, other)
    assert fused[40:].sum() > 0.1
    moved = bank.apply_pmf(0, fused, own)
    assert moved > 0
    np.testing.assert_allclose(bank.histogram_one(0), fused, atol=1e-12)
    assert_on_graph(bank, lab_net)


def test_refresh_recovers_an_impoverished_filter(lab_net):
    """A filter that holds no particle near a (parked) target finds it again only thanks to refresh.

    "Near" is the camera's footprint over the target: it covers the target's edge and the road of the
    opposite direction (lab_grid's edges are 30 m), and the filter may settle on either."""
    e = 30
    target = lab_net.positions(np.array([e]), np.array([lab_net.length[e] / 2]))
    masses = {}
    for seed in (3, 4, 7):
        for refresh in (0.0, 0.002):
            bank = make_bank(lab_net, U=1, N=4000, seed=seed, refresh_prob=refresh, speed_noise_mps=0.0)
            bank.edge[:] = 0  # everything on one far edge, parked
            bank.s[:] = 1.0
            bank.v[:] = 0.0
            cam = Cameras(0.0247, 0.2304, (64, 50), np.random.default_rng(4))
            for _ in range(400):
                bank.predict(0.25)
                bank.v[:] = 0.0
                inside = in_footprint(bank.positions(), target, np.array([0.0]), np.array([20.0]), (64, 50))
                z = cam.observe(np.array([True]))
                bank.update(cam.likelihood(z, inside))
                bank.resample_if_needed()
            masses[seed, refresh] = bank.w[inside].sum()
        assert masses[seed, 0.0] == 0.0
        assert masses[seed, 0.002] > 0.9, masses


def test_observe_equals_update_with_camera_likelihood(lab_net):
    """The fused camera kernel gives the same weights as the plain footprint test + likelihood."""
    from cosim.agents.camera import footprint_half_sizes

    a = make_bank(lab_net, U=3, N=3000, seed=8)
    b = make_bank(lab_net, U=3, N=3000, seed=8)
    rng = np.random.default_rng(2)
    cam = Cameras(0.03, 0.2, (64, 50), rng)
    for frame in range(5):
        xy = rng.random((3, 2)) * 120
        yaw = rng.random(3) * 6.28
        alt = np.array([20.0, 25.0, 30.0])
        z = np.array([1, 0, frame % 2])
        inside = in_footprint(b.positions(), xy, yaw, alt, (64, 50))
        b.update(cam.likelihood(z, inside))
        along, across = footprint_half_sizes(alt, (64, 50))
        a.observe(likelihood_factors(z, 0.03, 0.2), xy, yaw, along, across)
        np.testing.assert_allclose(a.w, b.w, rtol=1e-10)
        a.predict(0.25)
        b.predict(0.25)


def test_apply_pmf_never_empties_an_edge_the_fused_pmf_keeps(lab_net):
    bank = make_bank(lab_net, U=1, N=2000, seed=12)
    bank.edge[0] = np.arange(2000) % 10  # 200 particles on each of edges 0..9
    bank.w[0] = 1.0 / 2000
    own = bank.histogram_one(0)
    fused = np.zeros(lab_net.n_edges)
    fused[:20] = 0.05  # half the mass moves to edges 10..19, where the UAV has no particle
    moved = bank.apply_pmf(0, fused, own)
    assert moved == 1000  # half the particles: the most that may move
    np.testing.assert_allclose(bank.histogram_one(0), fused, atol=1e-12)


def test_apply_pmf_writes_the_new_histogram_and_keeps_the_heaviest_empty_edges(lab_net):
    """With more empty edges than N/2 particles can fill, the heaviest fused edges get particles first;
    ``out`` receives the row's new histogram (what the run loop keeps as the UAV's pmf)."""
    N = 60
    bank = make_bank(lab_net, U=1, N=N, seed=3)
    bank.edge[0] = 0  # every particle on edge 0
    bank.w[0] = 1.0 / N
    own = bank.histogram_one(0)
    fused = np.random.default_rng(1).random(lab_net.n_edges) + np.arange(lab_net.n_edges) * 0.05
    fused /= fused.sum()
    out = np.full(lab_net.n_edges, np.nan)
    moved = bank.apply_pmf(0, fused, own, out=out)
    assert moved == N // 2  # capped: half the particles move, the other half keep edge 0's mass
    np.testing.assert_array_equal(out, bank.histogram_one(0))
    got = np.nonzero(out[1:] > 0)[0] + 1
    heaviest = np.argsort(-fused[1:], kind="stable")[: got.size] + 1
    assert set(got) == set(heaviest)  # the edges that received particles are the heaviest ones
    np.testing.assert_allclose(out.sum(), 1.0, rtol=1e-12)
    assert_on_graph(bank, lab_net)


def test_apply_pmfs_equals_apply_pmf_row_by_row(lab_net):
    """The run loop's batched eq. 28 gives the same particles, draws and histograms as one call per UAV."""
    from cosim.belief.fusion import fuse

    def banks():
        b = make_bank(lab_net, U=3, N=2000, seed=9)
        b.edge[0] = np.where(b.edge[0] < 30, b.edge[0], 0)  # UAV 0 and 2 lack particles on some edges
        b.edge[2] = np.where(b.edge[2] > 20, b.edge[2], 79)
        b.w[:] = 1.0 / 2000
        return b

    a, b = banks(), banks()
    pmf = a.histogram()
    fused = np.stack([fuse(pmf[0], pmf[1]), pmf[1], fuse(pmf[2], pmf[0])])
    rows = np.array([True, False, True])
    out = pmf.copy()
    moved = a.apply_pmfs(fused, rows, out)
    assert moved[0] > 0 and moved[1] == 0 and moved[2] > 0
    ref = pmf.copy()
    for i in (0, 2):
        assert b.apply_pmf(i, fused[i], ref[i].copy(), out=ref[i]) == moved[i]
    for x, y in ((a.edge, b.edge), (a.s, b.s), (a.v, b.v), (a.w, b.w), (out, ref)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(out, a.histogram())
    np.testing.assert_allclose(out[[0, 2]], fused[[0, 2]], atol=1e-12)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("joint", [False, True])
def test_bank_fuse_inboxes_equals_fuse_inboxes_then_apply_pmfs(lab_net, joint, threads):
    """The Hellinger rules' one-pass comms tick (each receiver folds its inbox, then eq. 28 with relocation)
    gives the same particles, draws and histograms, bit for bit, as fuse_inboxes then apply_pmfs, serial or
    in parallel threads; with read-only messages as the engine passes them."""
    import numba

    from cosim.belief.fusion import fuse_inboxes

    def banks():
        b = make_bank(lab_net, U=4, N=1500, seed=11)
        b.edge[0] = np.where(b.edge[0] < 30, b.edge[0], 0)  # receivers that lack particles where others have mass
        b.edge[3] = np.where(b.edge[3] > 20, b.edge[3], 79)
        b.w[:] = 1.0 / 1500
        return b

    a, b = banks(), banks()
    payload = make_bank(lab_net, U=4, N=300, seed=12).histogram().astype(np.float32)
    payload.flags.writeable = False
    delivered = np.array([[0, 1, 0, 1], [1, 0, 0, 1], [0, 0, 0, 0], [1, 1, 0, 0]], dtype=bool)  # 2 hears nothing
    pa, pb = a.histogram(), b.histogram()
    fused, got = fuse_inboxes(pa, payload, delivered, joint=joint)
    moved = a.apply_pmfs(fused, got, pa)
    assert got.tolist() == [True, True, False, True] and moved[0] > 0 and moved[3] > 0
    numba.set_num_threads(threads)
    try:
        got_b = b.fuse_inboxes(pb, payload, delivered, joint=joint)
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    np.testing.assert_array_equal(got_b, got)
    for x, y in ((a.edge, b.edge), (a.s, b.s), (a.v, b.v), (a.w, b.w), (pa, pb)):
        np.testing.assert_array_equal(x, y)
    assert [g.random() for g in a.rngs] == [g.random() for g in b.rngs]  # the same draws
    np.testing.assert_array_equal(pb, b.histogram())
    with pytest.raises(ValueError, match="pmf"):
        b.fuse_inboxes(pb.astype(np.float32), payload, delivered)


def test_kth_smallest_equals_numpy_partition():
    """The relocation's threshold (the heap for small k, the quickselect otherwise) is np.partition's value,
    with ties, infinities (the protected first particle of each edge), sorted and constant inputs and every k;
    the input is left as it was."""
    from cosim.belief.particles import kth_smallest, quickselect

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 300, 4000):
        x = np.round(rng.random(n) * 20) / 20  # many ties
        x[rng.random(n) < 0.3] = np.inf
        for k in sorted({0, 1, n // 3, n - 1, min(63, n - 1), min(64, n - 1)}):
            if k < n:
                assert kth_smallest(x, k) == np.partition(x, k)[k], (n, k)
        for y in (x, np.sort(x), np.sort(x)[::-1].copy(), np.ones(n), rng.random(n)):
            before = y.copy()
            for k in sorted({0, n // 2, n - 1, min(64, n - 1)}):
                assert quickselect(y, k) == np.partition(y, k)[k], (n, k)
            assert np.array_equal(y, before)
    for n in range(1, 40):  # every k of small inputs with ties
        x = np.round(rng.random(n) * 4)
        x[rng.random(n) < 0.3] = np.inf
        assert [quickselect(x, k) for k in range(n)] == list(np.sort(x)), n
