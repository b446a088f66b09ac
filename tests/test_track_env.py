"""The PettingZoo env in track mode (issue 35 item 8): the episode runs to its time limit (a truncation, never a
termination at the acquisition), the default reward is the search's, and ``reward="custody"`` pays the seconds in
custody after the acquisition, which over an episode sum to the summary's custody; the env's trial is cosim run's."""

from __future__ import annotations

import pytest

pytest.importorskip("pettingzoo")

import cosim  # noqa: E402
from cosim.env import MIPolicy, parallel_env  # noqa: E402

TRACK = ["sim.mission=track", "sim.max_time_s=20"]


def _episode(reward: str, seed: int):
    env = parallel_env(None, overrides=TRACK, reward=reward)
    obs, _ = env.reset(seed=seed)
    policy = MIPolicy(env)
    rewards, ends = [], []
    while env.agents:
        obs, rew, term, trunc, _ = env.step(policy(obs))
        assert len(set(rew.values())) == 1  # every agent the same
        rewards.append(rew["uav_0"])
        ends.append((term["uav_0"], trunc["uav_0"]))
    s = env.sim.summary()
    env.close()
    return s, rewards, ends


def test_the_custody_reward_sums_to_the_summarys_custody_and_the_default_is_the_search_reward():
    s, rewards, ends = _episode("custody", 1)
    tr = s["track"]
    assert s["sim_time_s"] == 20.0 and tr["acquired_s"] is not None and 0.0 < tr["custody"] < 1.0  # (the trial)
    assert ends[-1] == (False, True) and not any(t or u for t, u in ends[:-1])  # a truncation at the limit only
    # -1 per second until the acquisition, +100 at it, then +1 per second of camera frames in custody
    assert sum(rewards) == pytest.approx(100.0 - tr["acquired_s"] + tr["custody"] * tr["frames"] * 0.25)
    assert sum(r > 90.0 for r in rewards) == 1  # the acquisition's step, once
    ref = cosim.run_trial(cosim.load_scenario(None, TRACK), 1)
    assert ref["track"] == tr  # the env's trial is cosim run's
    s2, rewards2, ends2 = _episode("search", 1)
    assert s2["track"] == tr and ends2 == ends
    assert sum(rewards2) == pytest.approx(100.0 - 20.0)  # the default: -1 per second, +100 at the acquisition


def test_a_custody_reward_needs_a_track_mode_scenario():
    with pytest.raises(ValueError, match='needs a track-mode scenario'):
        parallel_env(None, overrides=["sim.max_time_s=30"], reward="custody")
    with pytest.raises(ValueError, match="unknown reward 'time'"):
        parallel_env(None, overrides=TRACK, reward="time")


def test_a_planner_policy_of_a_planner_that_flies_more_than_edges_is_a_clear_error():
    """The follow planner answers with plans that hover and replan mid-edge: no env action says that."""
    from cosim.env import PlannerPolicy

    env = parallel_env(None, overrides=["sim.mission=track", "sim.max_time_s=10", "planner.kind=follow"],
                       reward="custody")
    try:
        obs, _ = env.reset(seed=1)
        with pytest.raises(ValueError, match="answered with a plan the env's actions .* cannot express"):
            env.step(PlannerPolicy(env)(obs))
    finally:
        env.close()


def test_the_track_env_passes_the_pettingzoo_api_test():
    from pettingzoo.test import parallel_api_test

    env = parallel_env(None, overrides=["sim.mission=track", "sim.max_time_s=10"], reward="custody")
    try:
        parallel_api_test(env, num_cycles=100)
    finally:
        env.close()
