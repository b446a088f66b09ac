"""The exact calibration measure (cosim.belief.calibration): a filter that is the true posterior of its data by
construction reads a ratio whose interval holds 1; one made over-confident on purpose does not; and the engine
sums each UAV's frames to the stopping time its mission says."""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.agents.camera import Cameras, footprint_half_sizes
from cosim.belief.bank import ParticleBank
from cosim.belief.calibration import Calibration, interval
from cosim.world.cache import scenario_network


@pytest.fixture(scope="module")
def grid6():
    return cosim.load_network(scenario_network(cosim.load_scenario(None, ["network.name=grid6"])))


def searches(net, *, trials: int, frames: int, filter_beta: float, seed: int, to_acquisition: bool = False,
             beta: float = 0.3, alpha: float = 0.05):
    """One UAV searching for a parked car (no motion: the filter's model is then the truth), each frame looking
    where its belief is (at a particle drawn by weight, as a planner looks where the mass is); the filter weighs
    each reading with ``filter_beta`` (the camera's truth: ``beta``). Each trial's frames are summed to its fixed
    end, or with ``to_acquisition`` only up to its first true positive (the old, biased measure)."""
    rng = np.random.default_rng(seed)
    cal = Calibration(1, stop_at_positive=False)
    along, across = footprint_half_sizes(40.0, (64.0, 50.0))
    cams = Cameras(alpha, beta, (64.0, 50.0), rng)
    cum = np.cumsum(net.area_length)
    alt = np.full(1, 40.0)
    for _ in range(trials):
        bank = ParticleBank(net, 1, 1500, max_speed_mps=1e-9, speed_noise_mps=0.0, refresh_prob=0.0,
                            rng=np.random.default_rng(int(rng.integers(2**32))))
        e = min(int(np.searchsorted(cum, rng.random() * cum[-1], "right")), net.n_edges - 1)  # (the filter's prior)
        car = net.positions(np.array([[e]]), np.array([[rng.random() * net.length[e]]]))[0, 0]
        for t in range(frames):
            j = min(int(np.searchsorted(np.cumsum(bank.w[0]), rng.random(), "right")), bank.N - 1)
            xy = net.positions(bank.edge[:, j:j + 1], bank.s[:, j:j + 1])[0]
            yaw = rng.random(1) * np.pi
            inside = cams.look(car[0], car[1], np.array([[xy[0, 0], xy[0, 1], 40.0]]), yaw)[2]
            z, _, _ = cams.detect(inside, alt)
            weighed = (np.where(z == 1, 1 - filter_beta, filter_beta), np.where(z == 1, alpha, 1 - alpha))
            bank.frame(0.25, weighed, xy, yaw, along, across, alt)
            cal.add(t * 0.25, bank.prior_mass.copy(), inside, z)
            if to_acquisition and z[0] == 1 and inside[0]:
                break
    return interval(cal.predicted.sum(), cal.seen.sum(), cal.variance.sum())


def test_an_exact_filter_reads_one_and_an_over_confident_one_does_not(grid6):
    exact = searches(grid6, trials=30, frames=80, filter_beta=0.3, seed=1)
    assert exact["seen"] > 400 and exact["calibrated"], exact
    # the filter thinks its camera never misses: a look that saw nothing clears the street, so it expects the car
    # under its next footprints more often than the car is there
    over = searches(grid6, trials=30, frames=80, filter_beta=0.02, seed=1)
    assert not over["calibrated"] and over["ratio"] > 1.0 and over["z_score"] < -1.96, over
    # the same exact filter summed only up to the acquisition (its first true positive) reads over-confident: the
    # acquisition is not a stopping time of the filter's data (a false positive does not end the trial)
    biased = searches(grid6, trials=30, frames=80, filter_beta=0.3, seed=1, to_acquisition=True)
    assert biased["ratio"] > 1.5 and not biased["calibrated"], biased


def test_the_interval_contains_one_exactly_when_the_sums_agree_within_their_spread():
    c = interval(100.0, 100, 90.0)
    assert c["calibrated"] and c["ratio"] == 1.0 and c["z_score"] == 0.0
    assert interval(130.0, 100, 90.0)["calibrated"] is False  # 30 > 1.96 √90 = 18.6
    assert interval(115.0, 100, 90.0)["calibrated"] is True
    p = interval(20.0, 10, 19.0)
    assert p["poisson_lo"] < p["ratio"] < p["poisson_hi"] and p["ratio_lo"] < 2.0 < p["ratio_hi"]


@pytest.mark.parametrize("mission, stopping", [("search", "first positive"), ("track", "end")])
def test_the_engine_sums_each_uav_to_its_missions_stopping_time(mission, stopping):
    sc = cosim.load_scenario(None, ["sim.max_time_s=40", f"sim.mission={mission}", "filter.particles=500",
                                    "camera.alpha=0.2"])  # (false positives within 40 s)
    s = cosim.run_trial(sc, 5)
    cal = s["belief"]["calibration"]
    assert cal["stopping"] == stopping and len(cal["per_uav"]) == 2
    frames = round(s["sim_time_s"] / 0.25)
    for u, a in zip(cal["per_uav"], s["agents"]):
        assert 0 < u["frames"] <= frames and u["variance"] <= u["predicted"]
        if mission == "track":
            assert u["frames"] == frames and u["stopped_s"] is None
        elif a["detections"]:  # stopped at its first positive reading
            assert u["stopped_s"] is not None and u["frames"] == round(u["stopped_s"] / 0.25)
    assert cal["predicted"] == pytest.approx(sum(u["predicted"] for u in cal["per_uav"]))
    if mission == "track":
        assert s["sim_time_s"] == 40.0
