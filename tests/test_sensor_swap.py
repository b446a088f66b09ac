"""One sensor model everywhere: a second sensor class, given as ``camera.sensor = "module:attr"``, is followed by the
cameras' draws and likelihood factors (and so the filters), the planners (mi's C_opt, eig's rates, the team's z = 0
looks) and the information half-life, without a change to any of them."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

import cosim
from cosim.agents.camera import Cameras
from cosim.agents.sensor import BinarySensor, Sensor, binary_mi, c_opt
from cosim.engine import plan_view, scenario_sensor
from cosim.planning.mi import best_path, edge_costs

#: a detector that gets worse with height: β grows by ``beta_per_m`` per metre above ``reference_m``, α in proportion
SENSOR_SOURCE = textwrap.dedent('''
    from dataclasses import dataclass

    import numpy as np

    from cosim.agents.sensor import Sensor


    class AltitudeSensor(Sensor):
        @dataclass(frozen=True)
        class Settings:
            reference_m: float = 10.0
            beta_per_m: float = 0.02

        def rates(self, alt_m):
            st = self.settings or self.Settings()
            h = np.asarray(alt_m, dtype=np.float64) - st.reference_m
            beta = np.clip(self.beta + st.beta_per_m * h, 0.0, 0.9)
            alpha = np.clip(self.alpha * (1.0 + h / st.reference_m), 0.0, 0.05)
            return alpha, beta
''')


@pytest.fixture(scope="module")
def altitude_sensor(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sensor")
    (folder / "altsensor.py").write_text(SENSOR_SOURCE)
    return folder


def scenario(folder, *over):
    path = folder / "alt.toml"
    path.write_text('[camera]\nsensor = "altsensor:AltitudeSensor"\nbeta_per_m = 0.03\nalpha = 0.01\nbeta = 0.05\n')
    return cosim.load_scenario(path, ["sim.max_time_s=30", "filter.particles=500", *over])


class Frames(cosim.Observer):
    def __init__(self):
        self.frames = []

    def on_camera(self, sim, fr):
        self.frames.append(fr)


def test_the_cameras_draw_with_the_sensors_rates_at_each_height(altitude_sensor):
    sc = scenario(altitude_sensor)
    sensor = scenario_sensor(sc)
    assert type(sensor).__name__ == "AltitudeSensor" and sensor.settings.beta_per_m == 0.03
    cams = Cameras(sc.camera.alpha, sc.camera.beta, (64, 50), np.random.default_rng(0), sensor=sensor)
    alt = np.array([10.0, 25.0, 35.0])
    n = 20_000  # frames of three cameras at these heights, as one frame of 3 n cameras
    z, lk_in, lk_out = cams.detect(np.ones(3 * n, dtype=bool), np.tile(alt, n))
    alpha, beta = sensor.rates(alt)
    assert beta.tolist() == pytest.approx([0.05, 0.5, 0.8])  # (0.05 + 0.03 per metre above 10 m)
    assert z.reshape(n, 3).mean(axis=0) == pytest.approx(1.0 - beta, abs=0.015)  # P(z = 1 | inside) = 1 - β(h)
    assert np.array_equal(lk_in.reshape(n, 3), np.where(z.reshape(n, 3) == 1, 1.0 - beta, beta))
    assert sensor.c_opt(25.0) == pytest.approx(c_opt(*sensor.rates_at(25.0)))
    assert sensor.information(0.3, 25.0) == pytest.approx(binary_mi(0.3, *sensor.rates_at(25.0)))
    assert sensor.miss_ratio(25.0) == pytest.approx(beta[1] / (1.0 - alpha[1]))


def test_every_component_follows_a_swapped_sensor(altitude_sensor):
    """A trial with the altitude sensor: each frame's likelihood factors (what the filters apply) are the sensor's at
    the cameras' heights, not camera.alpha / beta; mi plans on the sensor's C_opt at the UAV's height, eig sweeps
    with its rates, the half-life looks with it."""
    sc = scenario(altitude_sensor, "agents.altitude_m=20")
    obs = Frames()
    with cosim.Simulation(sc, seed=3, observers=[obs]) as sim:
        sim.reset()
        sensor = sim.parts.sensor
        view = plan_view(sim.trial, 0)
        alt = float(sim.state.uav_xyz[0, 2])
        assert view.c_opt == sensor.c_opt(alt) and view.c_opt != pytest.approx(c_opt(0.01, 0.05), abs=1e-3)
        planner = sim.planners[0]
        mirror = np.random.default_rng()
        mirror.bit_generator.state = planner.rng.bit_generator.state
        expect = best_path(sim.net, view.node, edge_costs(view.pmf, sensor.c_opt(alt), view.kappa, 10.0), 3, mirror)
        assert planner.plan(view).tolist() == expect.tolist()
        summary = sim.run()
    assert summary["status"] in ("captured", "censored")
    assert obs.frames
    for fr in obs.frames:
        alpha, beta = sensor.rates(fr.alt)
        z1 = fr.z == 1
        assert np.array_equal(fr.lk_in, np.where(z1, 1.0 - beta, beta))
        assert np.array_equal(fr.lk_out, np.where(z1, alpha, 1.0 - alpha))
    assert not np.allclose(obs.frames[0].lk_in, BinarySensor(0.01, 0.05).factors(obs.frames[0].z)[0])

    eig = scenario(altitude_sensor, "planner.kind=eig", "planner.horizon_s=5", "sim.max_time_s=5")
    with cosim.Simulation(eig, seed=3) as sim:
        sim.reset()
        pl, view = sim.planners[0], plan_view(sim.trial, 0)
        pl.plan(view)
        assert (pl.camera.alpha, pl.camera.beta) == sim.parts.sensor.rates_at(float(view.xyz[2]))
        assert pl.camera.beta != pytest.approx(0.05)


def test_the_half_life_looks_with_the_sensor(altitude_sensor):
    from cosim.study.halflife import information_half_life
    from cosim.world.cache import scenario_network

    grid6 = cosim.load_network(scenario_network(cosim.load_scenario(None, ["network.name=grid6"])))
    sc = scenario(altitude_sensor)
    sensor = scenario_sensor(sc)
    kw = dict(probes=2, particles=2000, horizon_s=4.0, check_s=2.0, seed=1)
    swapped = information_half_life(grid6, 4.0, sensor=sensor, altitude_m=30.0, **kw)
    alpha, beta = sensor.rates_at(30.0)
    same = information_half_life(grid6, 4.0, alpha=alpha, beta=beta, **kw)
    assert swapped["deficit0"] == same["deficit0"] and swapped["curve"] == same["curve"]
    assert swapped["deficit0"] != information_half_life(grid6, 4.0, alpha=0.01, beta=0.05, **kw)["deficit0"]
    assert isinstance(sensor, Sensor)
