"""The information half-life of a look (cosim.study.halflife) on a real grid network."""

import numpy as np
import pytest

import cosim
from cosim.study.halflife import information_half_life, streets
from cosim.world.cache import scenario_network
from cosim.world.network import load_network


@pytest.fixture(scope="module")
def grid6():
    return load_network(scenario_network(cosim.load_scenario(None, ["network.name=grid6"])))


def test_a_look_leaves_a_hole_that_refills_with_the_target_speed(grid6):
    """Right after a z = 0 look the street holds β of its share relative to the rest (deficit ≈ 1 − β); the hole
    refills, and a target four times faster refills it about four times sooner (the posterior's mass moves with
    the particles' speeds, uniform in [0, v_max])."""
    slow = information_half_life(grid6, 1.0, probes=6, particles=8000, horizon_s=900.0, seed=1)
    fast = information_half_life(grid6, 4.0, probes=6, particles=8000, horizon_s=900.0, seed=1)
    assert slow["deficit0"] == pytest.approx(1 - 0.05 / (1 - 0.01), abs=0.02)
    assert fast["half_life_s"] is not None and slow["half_life_s"] is not None
    assert 2.5 < slow["half_life_s"] / fast["half_life_s"] < 6.0
    curve = np.array(fast["curve"])[:, 1]
    assert curve[0] > 0.9 and curve[-1] < 0.15  # refilled by the end


def test_a_street_is_both_directions_of_a_two_way_road(grid6):
    e = 0
    (pair,) = streets(grid6, np.array([e]))
    assert len(pair) == 2 and grid6.from_node[pair[1]] == grid6.to_node[e] and grid6.to_node[pair[1]] == grid6.from_node[e]
