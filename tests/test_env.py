"""The PettingZoo environment (cosim.env): the API test, MIPolicy reproduces cosim run, seeded random
policies are reproducible, one live env per process."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

import cosim  # noqa: E402
from cosim.env import EIGPolicy, MIPolicy, PlannerPolicy, RandomPolicy, parallel_env  # noqa: E402

SHORT = ["sim.max_time_s=60"]


def test_parallel_api_test_passes():
    from pettingzoo.test import parallel_api_test

    env = parallel_env(None, overrides=SHORT)
    try:
        parallel_api_test(env, num_cycles=200)
        assert env.observation_space("uav_0") is env.observation_space("uav_0")
        assert env.action_space("uav_1") is env.action_space("uav_1")
    finally:
        env.close()


def _episode(env, policy, seed):
    obs, infos = env.reset(seed=seed)
    pol = policy(env) if isinstance(policy, type) else policy
    total, steps = 0.0, 0
    while env.agents:
        obs, rew, term, trunc, infos = env.step(pol(obs))
        total += rew["uav_0"]
        steps += 1
    s = env.sim.summary()
    env.close()
    return s, total, steps


@pytest.mark.parametrize("seed", [7, 2, 3])
def test_mi_policy_reproduces_cosim_run(seed):
    s, total, steps = _episode(parallel_env(None, overrides=["sim.max_time_s=120"]), MIPolicy, seed)
    ref = cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=120"]), seed)
    assert s["status"] == ref["status"] and s["acquisition_time_s"] == ref["acquisition_time_s"]
    assert [a["distance_m"] for a in s["agents"]] == [a["distance_m"] for a in ref["agents"]]
    assert steps > 10
    if s["status"] == "captured":  # -1 per simulated second, +100 at acquisition
        assert total == pytest.approx(100.0 - s["acquisition_time_s"])


def test_a_trips_target_and_the_destinations_filter_run_in_the_env_as_in_cosim_run():
    """Issue 26 from the env: a SUMO-routed target and filters that carry destinations give cosim run's trial."""
    over = ["sim.max_time_s=60", 'target.behaviour="trips"', 'filter.motion="destinations"']
    s = _episode(parallel_env(None, overrides=over), MIPolicy, 6)[0]
    ref = cosim.run_trial(cosim.load_scenario(None, over), 6)
    assert s["sim_time_s"] == ref["sim_time_s"] and s["acquisition_time_s"] == ref["acquisition_time_s"]
    assert [a["distance_m"] for a in s["agents"]] == [a["distance_m"] for a in ref["agents"]]
    assert s["target"] == ref["target"] and s["target"]["behaviour"] == "trips"


@pytest.mark.parametrize("team", ["sequential", "partition"])
def test_mi_policy_follows_the_team_mode_as_cosim_run_does(team):
    """Under sequential each UAV plans on the plans its lower-id mates made at the same tick and hears its mates'
    whole plans; the env's MIPolicy gives the trial of cosim run."""
    over = ["sim.max_time_s=90", "agents.count=3", "comms.radius_frac=1.0", f"planner.team={team}"]
    s = _episode(parallel_env(None, overrides=over), MIPolicy, 4)[0]
    ref = cosim.run_trial(cosim.load_scenario(None, over), 4)
    assert s["sim_time_s"] == ref["sim_time_s"] and s["acquisition_time_s"] == ref["acquisition_time_s"]
    assert [a["distance_m"] for a in s["agents"]] == [a["distance_m"] for a in ref["agents"]]
    assert [a["bytes_sent"] for a in s["agents"]] == [a["bytes_sent"] for a in ref["agents"]]


def test_eig_policy_reproduces_cosim_run():
    over = ["sim.max_time_s=60", "planner.kind=eig"]
    s = _episode(parallel_env(None, overrides=over), EIGPolicy, 3)[0]
    ref = cosim.run_trial(cosim.load_scenario(None, over), 3)
    assert s["sim_time_s"] == ref["sim_time_s"] and s["acquisition_time_s"] == ref["acquisition_time_s"]
    assert [a["distance_m"] for a in s["agents"]] == [a["distance_m"] for a in ref["agents"]]
    assert sum(a["distance_m"] for a in s["agents"]) > 100.0
    with pytest.raises(ValueError, match="planner.kind = 'eig'"):
        EIGPolicy(parallel_env(None, overrides=SHORT))
    env = parallel_env(None, overrides=over)
    assert _episode(env, PlannerPolicy, 3)[0]["agents"] == s["agents"]


def test_random_policies_are_reproducible_and_random_policy_is_the_baseline():
    def seeded(seed):
        rng = np.random.default_rng(seed)

        def pol(obs):
            return {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()
                    if o["action_mask"].any()}
        return pol

    a = _episode(parallel_env(None, overrides=SHORT), seeded(5), 11)[0]
    b = _episode(parallel_env(None, overrides=SHORT), seeded(5), 11)[0]
    strip = lambda s: {k: v for k, v in s.items() if k != "timing"}  # noqa: E731
    assert strip(a) == strip(b)
    over = SHORT + ["planner.kind=random"]
    s = _episode(parallel_env(None, overrides=over), RandomPolicy, 4)[0]
    ref = cosim.run_trial(cosim.load_scenario(None, over), 4)
    assert strip(s)["acquisition_time_s"] == ref["acquisition_time_s"]
    assert [x["distance_m"] for x in s["agents"]] == [x["distance_m"] for x in ref["agents"]]


def test_a_second_live_env_is_a_clear_error_and_bad_actions_are_named():
    one, two = parallel_env(None, overrides=SHORT), parallel_env(None, overrides=SHORT)
    try:
        obs, infos = one.reset(seed=1)
        with pytest.raises(cosim.engine.LiveSimulationError, match="one simulation per process"):
            two.reset(seed=2)
        deciding = [a for a, inf in infos.items() if inf["deciding"]]
        assert deciding and all(obs[a]["action_mask"].any() for a in deciding)
        with pytest.raises(ValueError, match="must act"):
            one.step({})
        with pytest.raises(ValueError, match="not one of"):
            one.step({a: 99 for a in deciding})
    finally:
        one.close()
        two.close()


def test_a_policy_may_decide_for_some_agents_and_an_action_must_agree_with_its_plan():
    env = parallel_env(None, overrides=SHORT)
    try:
        obs, infos = env.reset(seed=3)
        assert infos["uav_0"]["deciding"] and infos["uav_1"]["deciding"]  # the first legs
        start = infos["uav_1"]["node"]
        acts = MIPolicy(env, agents=["uav_0"])(obs)
        assert list(acts) == ["uav_0"]
        n = int(obs["uav_0"]["action_mask"].sum())
        assert n > 1  # (the lab grid's corner junctions have two out-edges)
        with pytest.raises(ValueError, match="decided with its planner"):
            env.step({"uav_0": (acts["uav_0"] + 1) % n, "uav_1": 0})
        env.step({**acts, "uav_1": 0})
        assert int(env.sim.state.paths[1][0]) == int(env.net.out_edges(start)[0])  # uav_1 flies the edge it was given
    finally:
        env.close()
