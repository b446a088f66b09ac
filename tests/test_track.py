"""Custody in track-mode trials (issue 35, "Done when"), on the real lab grid with SUMO: a car standing under a
hovering UAV is in custody every frame; a car that drives under a building (a forced occlusion) is lost for as
long as it is hidden; and the summary's ``track`` block agrees with the custody, gaps, losses, error and mass
near the car recomputed here from a per-frame trace that an observer records (the engine's public state only)."""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.engine import Observer, Simulation

FRAME_S = 0.25  # camera.rate_hz = 4 (the lab grid's)


class Trace(Observer):
    """Per camera frame: its time, which footprints hold the car (and see it), the readings, the car, the UAVs, and
    with ``particles`` each UAV's particles (edge, s, w)."""

    def __init__(self, particles: bool = False):
        self.particles = particles
        self.rows: list[dict] = []

    def on_camera(self, sim, frame) -> None:
        st = sim.state
        row = {"t": float(frame.t), "inside": st.in_footprint.copy(), "z": np.array(frame.z, dtype=int),
               "car": (float(st.target.x), float(st.target.y)), "uav": st.uav_xyz.copy()}
        if self.particles:
            p = st.particles
            row.update(edge=p.edge.copy(), s=p.s.copy(), w=p.w.copy())
        self.rows.append(row)


def _runs(held: np.ndarray) -> list[tuple[int, int]]:
    """(first frame, frames) of each maximal run of False in ``held``."""
    out, start = [], None
    for k, h in enumerate(list(held) + [True]):
        if not h and start is None:
            start = k
        elif h and start is not None:
            out.append((start, k - start))
            start = None
    return out


def _after_acquisition(rows: list[dict]) -> tuple[float, list[dict]]:
    """The acquisition's time (the first frame with a true detection) and the frames after it."""
    k = next(i for i, r in enumerate(rows) if (r["inside"] & (r["z"] == 1)).any())
    return rows[k]["t"], rows[k + 1:]


def test_a_car_standing_under_a_hovering_uav_is_in_custody_every_frame():
    """The car stands (0.01 m/s: 0.2 m in the trial) and the follow planner's UAV starts over it, acquires it at the
    first frame and hovers over it: every frame after the acquisition has the car in the footprint, so custody is
    1, there is no gap, and every second of ``custody_1hz`` is held; the detections are the sensor's (beta)."""
    over = ["sim.mission=track", "sim.max_time_s=20", "planner.kind=follow", "agents.count=1", "agents.speed_mps=5",
            "agents.altitude_m=40", "target.max_speed_mps=0.01", "filter.particles=500", "camera.beta=0.05"]
    with Simulation(cosim.load_scenario(None, over), 2) as sim:  # where the car stands in this trial
        sim.reset()
        x, y = sim.state.target.x, sim.state.target.y
    trace = Trace()
    s = cosim.run_trial(cosim.load_scenario(None, over + [f"agents.start=[[{x}, {y}]]"]), 2, observers=[trace])
    tr = s["track"]
    t0, after = _after_acquisition(trace.rows)
    assert tr["acquired_s"] == t0 == FRAME_S and s["status"] == "captured" and s["sim_time_s"] == 20.0
    assert tr["frames"] == len(after) == round((20.0 - t0) / FRAME_S)
    assert all(r["inside"][0] for r in after)  # the trace: in the footprint at every frame
    car = np.array([r["car"] for r in after])
    assert np.ptp(car, axis=0).max() < 0.5  # the car stands
    uav = np.array([r["uav"][0, :2] for r in after[-40:]])
    assert np.ptp(uav, axis=0).max() < 0.5  # the UAV hovers (the last 10 s)
    assert tr["custody"] == 1.0 and tr["gaps"] == tr["losses"] == 0 and tr["lost_s"] == 0.0
    assert tr["loss_lengths_s"] == tr["reacquire_s"] == [] and tr["first_loss_s"] is None
    assert tr["custody_1hz"] == "1" * 20
    assert tr["detected_share"] == pytest.approx(np.mean([r["z"][0] == 1 for r in after]))
    assert 0.85 < tr["detected_share"] < 1.0  # beta = 0.05: some frames miss the car it holds
    assert tr["mass_near"]["best"] > 0.9 and tr["error_m"]["best"]["p95"] < 20.0


def test_a_car_hidden_under_a_building_is_lost_for_as_long_as_it_is_hidden(tmp_path):
    """A forced occlusion: a 1 km tall block over the east of the grid (x >= 45 m, mid-block between two rows of
    junctions) and one UAV 300 m above x = 30 m, whose footprint holds the whole grid and whose rays to the car
    west of the block never cross it: the car is seen exactly when it is west of x = 45 m. Every custody gap is
    then a stretch of the car's drive inside the block, and the losses (gaps > 1 s) have those stretches'
    lengths, the last one still open at the end."""
    from cosim.world.buildings import write_box_buildings

    block = write_box_buildings(tmp_path / "block.buildings.npz", [(45.0, -100.0, 300.0, 300.0, 1000.0)])
    over = ["sim.mission=track", "sim.max_time_s=30", "agents.count=1", "agents.start=[[30.0, 60.0]]",
            "agents.altitude_m=300", "agents.speed_mps=0.01", "filter.particles=200", "track.loss_s=1",
            "camera.beta=0.05", "camera.occlusion=true", f'network.buildings="{block}"']
    trace = Trace()
    s = cosim.run_trial(cosim.load_scenario(None, over), 20, observers=[trace])
    tr = s["track"]
    t0, after = _after_acquisition(trace.rows)
    hidden = np.array([r["car"][0] >= 45.0 for r in after])
    held = np.array([bool(r["inside"].any()) for r in after])
    edge = np.array([abs(r["car"][0] - 45.0) < 1.0 for r in after])  # (the block's raster: 1 m cells)
    assert (held != hidden)[~edge].all()  # seen exactly when west of the block
    want = [n * FRAME_S for _, n in _runs(~hidden)]
    assert len(want) >= 2 and hidden[-1] and not hidden[0]  # (the trial: losses, the last one open)
    got = tr["loss_lengths_s"]
    assert len(got) == len([w for w in want if w > 1.0]) == tr["losses"]
    assert got == pytest.approx([w for w in want if w > 1.0], abs=2 * FRAME_S)  # (a frame at each end: the raster)
    assert tr["reacquire_s"] == got[:-1] and tr["lost_s"] == pytest.approx(sum(got))
    assert tr["acquired_s"] == t0 and tr["custody"] == pytest.approx(held.mean())
    # the expected length from the drive itself: the car is at most target.max_speed_mps (8 m/s) fast, so a loss
    # lasts at least the time it takes to drive the way in the block the trace shows it drove
    for (k, n), g in zip([r for r in _runs(~hidden) if r[1] * FRAME_S > 1.0], got):
        car = np.array([after[j]["car"] for j in range(max(k - 1, 0), min(k + n + 1, len(after)))])
        assert g >= np.hypot(*np.diff(car, axis=0).T).sum() / 8.0 - 2 * FRAME_S


def _each_second(after: list[dict], held: np.ndarray, t0: float) -> str:
    """``custody_1hz``: the custody of the first frame of each whole second since the acquisition."""
    out = ""
    for r, h in zip(after, held):
        if r["t"] - t0 >= len(out) - 1e-9:
            out += "1" if h else "0"
    return out


def _estimate(net, edge, s, w, car, near_m):
    """One UAV's belief estimate (docs/method.md: the point of its mode edge at the weighted mean distance of that
    edge's particles), its distance to the car and the mass within ``near_m`` of the car, recomputed."""
    mode = int(np.argmax(np.bincount(edge, weights=w, minlength=net.n_edges)))
    on = edge == mode
    x, y = net.positions(np.array([[mode]]), np.array([[np.dot(w[on], s[on]) / w[on].sum()]]))[0, 0]
    pos = net.positions(edge[None, :], s[None, :])[0]
    return float(np.hypot(x - car[0], y - car[1])), float(w[np.hypot(*(pos - car).T) <= near_m].sum())


def test_the_summary_agrees_with_custody_recomputed_from_a_per_frame_trace():
    """Two UAVs with the follow planner on street-speed filters, a driving car: an observer records every frame
    (footprints, readings, the car, each UAV's particles) and the test recomputes the whole ``track`` block."""
    from cosim.world.cache import scenario_network

    over = ["sim.mission=track", "sim.max_time_s=40", "planner.kind=follow", 'filter.speed="street"',
            "filter.particles=1000", "track.loss_s=2", "track.near_m=30"]
    sc = cosim.load_scenario(None, over)
    trace = Trace(particles=True)
    tr = cosim.run_trial(sc, 2, observers=[trace])["track"]
    net = cosim.load_network(scenario_network(sc))
    t0, after = _after_acquisition(trace.rows)
    held = np.array([bool(r["inside"].any()) for r in after])
    gaps = [n * FRAME_S for _, n in _runs(held)]
    losses = [g for g in gaps if g > 2.0]
    assert losses and not held.all() and held.any()  # (the trial: losses and custody both)
    first = next(k for k, n in _runs(held) if n * FRAME_S > 2.0)
    want = {"acquired_s": t0, "frames": len(after), "custody": held.mean(),
            "detected_share": np.mean([(r["inside"] & (r["z"] == 1)).any() for r in after]),
            "gaps": len(gaps), "losses": len(losses), "lost_s": sum(losses), "loss_lengths_s": losses,
            "reacquire_s": losses if held[-1] else losses[:-1], "first_loss_s": after[first]["t"] - t0,
            "custody_1hz": _each_second(after, held, t0)}
    for k, v in want.items():
        assert tr[k] == pytest.approx(v, abs=1e-9), k
    est = np.array([[_estimate(net, r["edge"][i], r["s"][i], r["w"][i], np.array(r["car"]), 30.0)
                     for i in range(2)] for r in after])  # (frames, UAV, [error, mass])
    err, mass = est[..., 0], est[..., 1]
    best = err.min(axis=1)
    assert tr["error_m"]["best"] == pytest.approx({"median": np.median(best), "p95": np.percentile(best, 95)})
    for got, e in zip(tr["error_m"]["per_uav"], err.T):
        assert got == pytest.approx({"median": np.median(e), "p95": np.percentile(e, 95)})
    assert tr["mass_near"]["best"] == pytest.approx(mass.max(axis=1).mean())
    assert tr["mass_near"]["per_uav"] == pytest.approx(mass.mean(axis=0).tolist())


def _locate_numpy(net, pmf, edge, s, v, w, r, rt, horizon):
    """FollowPlanner.locate's formula as it was written in numpy (before its kernel): the reference."""
    e = int(np.argmax(pmf))
    on = edge == e
    tot = float(w[on].sum())
    s0 = float(np.dot(w[on], s[on]) / tot) if tot > 0 else float(net.length[e]) / 2
    x, y = (float(c) for c in net.positions(np.array([[e]]), np.array([[s0]]))[0, 0])
    bb = net.lut_bbox
    gx = np.maximum(np.maximum(bb[:, 0] - x, 0.0), x - bb[:, 2])
    gy = np.maximum(np.maximum(bb[:, 1] - y, 0.0), y - bb[:, 3])
    m = np.flatnonzero((gx * gx + gy * gy <= r * r)[edge])
    if m.size == 0:
        return 0.0, x, y, x, y, e
    em, sm, wm = edge[m], s[m], w[m]
    now = net.positions(em[None, :], sm[None, :])[0]
    near = ((now[:, 0] - x) ** 2 + (now[:, 1] - y) ** 2) <= r * r
    mass = float(wm[near].sum())
    if mass <= 0:
        return 0.0, x, y, x, y, e
    close = near & (((now[:, 0] - x) ** 2 + (now[:, 1] - y) ** 2) <= rt * rt)
    if not (wm[close].sum() > 0):
        close = near
    later = net.positions(em[None, close], np.minimum(sm[close] + v[m][close] * horizon, net.length[em[close]])[None, :])[0]
    wc = wm[close]
    px, py = (float(c) for c in (wc @ later) / float(wc.sum()))
    return mass, x, y, px, py, e


def test_the_follow_planners_compiled_estimate_is_its_numpy_formula(lab_net):
    """The follow planner's estimate (mode edge, its point, the mass near it, the point it flies to) from its kernel
    equals the numpy formula it replaced, to rounding, on beliefs concentrated on one street, spread over the
    grid, with no weight near the mode, and with no particle near it at all."""
    from cosim.common.arrays import readonly
    from cosim.planning.follow import _locate

    net, rng = lab_net, np.random.default_rng(5)
    N, E = 2000, lab_net.n_edges
    for case in range(40):
        spread = case % 4
        edge = (rng.integers(0, E, N) if spread else np.full(N, rng.integers(E))).astype(np.int32)
        if spread == 1:  # most mass on two edges
            edge[: N // 2] = int(edge[0])
        s = rng.uniform(0, 1, N) * net.length[edge]
        v = rng.uniform(0, 4, N)
        w = rng.exponential(1, N)
        w /= w.sum()
        pmf = np.bincount(edge, weights=w, minlength=E)
        if spread == 3:  # the mode's own particles without weight: its point is the edge's middle
            w[edge == int(np.argmax(pmf))] = 0.0
        r, rt = (40.0, 15.0) if case % 5 else (1e-3, 1e-3)
        got = _locate(net.arrays, readonly(pmf), readonly(edge), readonly(s), readonly(v), readonly(w), r, rt, 1.0)
        want = _locate_numpy(net, pmf, edge, s, v, w, r, rt, 1.0)
        assert got[5] == want[5], case
        np.testing.assert_allclose(got[:5], want[:5], rtol=1e-9, atol=1e-9, err_msg=str(case))
