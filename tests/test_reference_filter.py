"""The plain reference filter (tools/reference_filter.py) as an oracle for the batched ParticleBank.

Both consume their generators in the same order (see the reference's docstring), so from the same
state and the same generator per UAV (the bank's row i draws only from its ``rng[i]``) they must give the
same particles and edge histograms:

* U = 1 with the full model (speed noise, refresh, resampling): identical, frame after frame, both
  for the bank's one-pass ``frame`` (what the run loop calls) and for its separate stages;
* U = 1 with long frames (several junctions per particle per frame): identical;
* U = 4 (batched ``frame``, its rows in parallel threads when there are two) with the full model:
  identical to four reference filters, each with its own stream.
 Its positions may come from a lookup table that
cuts polyline corners by < LUT_STEP_M / 2, the reference's from the exact polylines; with these
seeds no particle sits that close to a footprint border at a corner, so the decisions agree.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from cosim.belief.particles import ParticleBank
from cosim.agents.camera import Cameras, footprint_half_sizes, in_footprint

_SPEC = importlib.util.spec_from_file_location(
    "reference_filter", Path(__file__).resolve().parent.parent / "tools" / "reference_filter.py")
reference_filter = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(reference_filter)
ReferenceFilter = reference_filter.ReferenceFilter

ALPHA, BETA, FOV, ALT = 0.0247, 0.2304, (64.0, 50.0), 20.0


def _poses(net, U, frames, seed):
    """A fixed sequence of UAV poses (on junctions, random yaw) and detections for the test."""
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, net.n_nodes, size=(frames, U))
    xy = net.node_xy[nodes]
    yaw = rng.uniform(-math.pi, math.pi, size=(frames, U))
    z = (rng.random((frames, U)) < 0.15).astype(np.int8)
    return xy, yaw, z


def _bank_frame(bank, cams, dt, z, xy, yaw, one_pass=True):
    along, across = footprint_half_sizes(np.full(bank.U, ALT), FOV)
    if one_pass:
        return bank.frame(dt, cams.factors(z), xy, yaw, along, across)
    bank.predict(dt)
    bank.observe(cams.factors(z), xy, yaw, along, across)
    bank.resample_if_needed()
    return bank.histogram()


@pytest.mark.parametrize("dt,one_pass", [(0.25, True), (0.25, False), (9.0, True)])
def test_single_uav_full_model_identical(lab_net, dt, one_pass):
    N, frames = 4000, 60
    bank = ParticleBank(lab_net, 1, N, max_speed_mps=8.0, speed_noise_mps=1.0, refresh_prob=0.002,
                        rng=[np.random.default_rng(11)])
    ref = ReferenceFilter(lab_net, N, max_speed_mps=8.0, speed_noise_mps=1.0, refresh_prob=0.002,
                          rng=np.random.default_rng(11))
    # the same prior from the same draws
    np.testing.assert_array_equal(bank.edge[0], ref.edge)
    np.testing.assert_array_equal(bank.s[0], ref.s)
    cams = Cameras(ALPHA, BETA, FOV, np.random.default_rng(0))
    xy, yaw, z = _poses(lab_net, 1, frames, 5)
    for f in range(frames):
        h_bank = _bank_frame(bank, cams, dt, z[f], xy[f], yaw[f], one_pass)[0]
        h_ref = ref.step(dt, int(z[f, 0]), xy[f, 0], float(yaw[f, 0]), ALT, alpha=ALPHA, beta=BETA, fov_deg=FOV)
        np.testing.assert_array_equal(bank.edge[0], ref.edge, err_msg=f"frame {f}")
        np.testing.assert_allclose(bank.s[0], ref.s, rtol=0, atol=1e-9, err_msg=f"frame {f}")
        np.testing.assert_allclose(h_bank, h_ref, rtol=0, atol=1e-12, err_msg=f"frame {f}")
    assert bank.resamples[0] == ref.resamples > 5  # resampling really happened, in the same frames
    assert ref.collapses == bank.collapses[0] == 0


def test_positions_and_footprint_match_cosim(lab_net):
    rng = np.random.default_rng(3)
    ref = ReferenceFilter(lab_net, 2000, max_speed_mps=8.0, rng=rng)
    pts = ref.positions()
    exact = getattr(lab_net, "positions_exact", lab_net.positions)
    np.testing.assert_allclose(pts, exact(ref.edge, ref.s), rtol=0, atol=1e-9)
    # RoadNetwork.positions may use a lookup table sampled every LUT_STEP_M metres along each edge:
    # exact on straight parts, corners cut by less than LUT_STEP_M / 2
    import cosim.world.network as network

    tol = getattr(network, "LUT_STEP_M", 0.0) / 2 + 1e-9
    assert np.abs(pts - lab_net.positions(ref.edge, ref.s)).max() <= tol
    xy, yaw = lab_net.node_xy[7], 0.7
    mine = ref.in_footprint(pts, xy, yaw, ALT, FOV)
    theirs = in_footprint(pts[None], xy[None], np.array([yaw]), np.array([ALT]), FOV)[0]
    np.testing.assert_array_equal(mine, theirs)
    assert 0 < mine.sum() < mine.size


def test_batched_bank_matches_per_uav_reference(lab_net):
    U, N, frames, dt, vmax = 4, 4000, 40, 0.25, 8.0
    bank = ParticleBank(lab_net, U, N, max_speed_mps=vmax, speed_noise_mps=1.0, refresh_prob=0.002,
                        rng=[np.random.default_rng(21 + i) for i in range(U)])
    refs = []
    for i in range(U):
        stream = np.random.default_rng(21 + i)
        stream.random(N)  # row i's prior draws (positions, then speeds), so the streams line up
        stream.random(N)
        refs.append(ReferenceFilter.from_bank(bank, i, stream))
    cams = Cameras(ALPHA, BETA, FOV, np.random.default_rng(0))
    xy, yaw, z = _poses(lab_net, U, frames, 9)
    for f in range(frames):
        h_bank = _bank_frame(bank, cams, dt, z[f], xy[f], yaw[f])
        for i, r in enumerate(refs):  # one UAV after the other, each its whole frame
            h_ref = r.step(dt, int(z[f, i]), xy[f, i], float(yaw[f, i]), ALT, alpha=ALPHA, beta=BETA, fov_deg=FOV)
            np.testing.assert_array_equal(bank.edge[i], r.edge, err_msg=f"frame {f} UAV {i}")
            np.testing.assert_allclose(bank.v[i], r.v, rtol=0, atol=1e-12, err_msg=f"frame {f} UAV {i}")
            np.testing.assert_allclose(h_bank[i], h_ref, rtol=0, atol=1e-12, err_msg=f"frame {f} UAV {i}")
    assert np.array_equal(bank.resamples, [r.resamples for r in refs])
    assert bank.resamples.sum() > 0


def test_one_pass_frame_equals_the_stages_for_one_uav(lab_net):
    """frame() is predict + observe + resample_if_needed + histogram, draw for draw (U = 1)."""
    kw = dict(max_speed_mps=8.0, speed_noise_mps=1.0, refresh_prob=0.01, rng=None)
    a = ParticleBank(lab_net, 1, 3000, **{**kw, "rng": np.random.default_rng(2)})
    b = ParticleBank(lab_net, 1, 3000, **{**kw, "rng": np.random.default_rng(2)})  # the same spawned child
    cams = Cameras(ALPHA, BETA, FOV, np.random.default_rng(0))
    xy, yaw, z = _poses(lab_net, 1, 30, 4)
    for f in range(30):
        ha = _bank_frame(a, cams, 0.5, z[f], xy[f], yaw[f], one_pass=True)
        hb = _bank_frame(b, cams, 0.5, z[f], xy[f], yaw[f], one_pass=False)
        np.testing.assert_array_equal(ha, hb)
        np.testing.assert_array_equal(a.w, b.w)
        np.testing.assert_array_equal(a.s, b.s)
    assert a.resamples[0] == b.resamples[0] > 0


@pytest.mark.parametrize("z", [0, 1])
def test_collapse_recovers_like_the_bank(lab_net, z):
    """alpha = 0 and a detection far from every particle: both re-seed the prior from the same draws."""
    N = 500
    bank = ParticleBank(lab_net, 1, N, max_speed_mps=8.0, rng=[np.random.default_rng(4)])
    ref = ReferenceFilter(lab_net, N, max_speed_mps=8.0, rng=np.random.default_rng(4))
    lik = np.zeros(N) if z else np.full(N, np.nan)
    bank.update(lik[None])
    ref.update(lik)
    assert bank.collapses[0] == ref.collapses == 1
    np.testing.assert_array_equal(bank.edge[0], ref.edge)
    np.testing.assert_allclose(bank.histogram()[0], ref.histogram(), rtol=0, atol=1e-12)


def test_rows_have_their_own_streams_and_any_thread_count_gives_the_same_bank(lab_net):
    """Row i draws only from ``rng[i]`` (so a row's particles do not depend on its team mates'), a single
    generator stands for its ``spawn(U)`` children, and the parallel frame equals the serial one."""
    import numba

    from cosim.belief.particles import parallel_rows

    U, N = 3, 2000
    cams = Cameras(ALPHA, BETA, FOV, np.random.default_rng(0))
    xy, yaw, z = _poses(lab_net, U, 25, 5)
    banks = []
    for threads in (1, 2):
        numba.set_num_threads(threads)
        try:
            assert parallel_rows(U) == (threads == 2)
            bank = ParticleBank(lab_net, U, N, max_speed_mps=8.0, refresh_prob=0.01, rng=np.random.default_rng(6))
            hist = [_bank_frame(bank, cams, 0.5, z[f], xy[f], yaw[f]) for f in range(25)]
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        banks.append((bank, hist))
    (a, ha), (b, hb) = banks
    np.testing.assert_array_equal(np.asarray(ha), np.asarray(hb))
    np.testing.assert_array_equal(a.s, b.s)
    assert a.resamples.sum() > 0
    # row 1 alone, from the same child stream, makes the same frames as row 1 of the team
    solo = ParticleBank(lab_net, 1, N, max_speed_mps=8.0, refresh_prob=0.01,
                        rng=[np.random.default_rng(6).spawn(U)[1]])
    cams.rng = np.random.default_rng(0)
    for f in range(25):
        lk = cams.factors(z[f])
        solo.frame(0.5, (lk[0][1:2], lk[1][1:2]), xy[f][1:2], yaw[f][1:2],
                   *footprint_half_sizes(np.full(1, ALT), FOV))
    np.testing.assert_array_equal(solo.edge[0], a.edge[1])
    with pytest.raises(ValueError, match="one per UAV"):
        ParticleBank(lab_net, 2, 10, max_speed_mps=8.0, rng=[np.random.default_rng(1)])
