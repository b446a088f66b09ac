"""The PettingZoo ``ParallelEnv`` over the engine (:class:`CosimParallelEnv`; see the package docstring)."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as exc:  # pragma: no cover - the extra is missing
    raise ImportError("cosim.env needs the 'env' extra: pip install 'cosim[env]' (pettingzoo, gymnasium)") from exc

from cosim.agents.radio import in_range
from cosim.config.scenario import Scenario, load_scenario
from cosim.engine import Simulation
from cosim.world.cache import scenario_network
from cosim.world.network import load_network

#: the env's rewards (``reward=``): "search" (the default: time to the acquisition) | "custody" (track mode)
REWARDS = ("search", "custody")


class CosimParallelEnv(ParallelEnv):
    """UAVs as PettingZoo agents: each chooses its next edge at a junction (the engine's external decider)."""

    metadata = {"name": "cosim_search_v0", "render_modes": []}

    def __init__(self, scenario: Scenario | str | None = None, *, overrides: list[str] = (),
                 time_penalty_per_s: float = 1.0, capture_bonus: float = 100.0, seed: int = 0,
                 reward: str = "search", custody_reward_per_s: float = 1.0):
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, list(overrides))
        if isinstance(scenario, Scenario) and overrides:
            raise ValueError("give overrides with a scenario file or None, not with a Scenario object")
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; expected one of {', '.join(REWARDS)}")
        if reward == "custody" and sc.sim.mission != "track":
            raise ValueError('reward="custody" needs a track-mode scenario (sim.mission = "track"), got '
                             f"sim.mission = {sc.sim.mission!r}")
        self.scenario = sc
        self.reward = reward
        self.time_penalty_per_s = float(time_penalty_per_s)
        self.capture_bonus = float(capture_bonus)
        self.custody_reward_per_s = float(custody_reward_per_s)
        self.acquired = False  #: the car was acquired in this episode
        self.in_view = 0  #: the custody measure's frames in custody at the last step
        self.possible_agents = [f"uav_{i}" for i in range(sc.agents.count)]
        self.agents: list[str] = []
        self.sim: Simulation | None = None
        self.seed = int(seed)  #: the seed of the next reset() without one
        self.net = load_network(scenario_network(sc))  # for the spaces (SUMO starts at reset)
        self.max_degree = int(max(1, np.diff(self.net.node_out_ptr).max()))
        U, E = sc.agents.count, self.net.n_edges
        big = np.float32(1e7)
        self.obs_space = spaces.Dict({
            "pose": spaces.Box(-big, big, (4,), np.float32),
            "pmf": spaces.Box(0.0, 1.0, (E,), np.float32),
            "team_xyz": spaces.Box(-big, big, (U, 3), np.float32),
            "team_in_range": spaces.MultiBinary(U),
            "action_mask": spaces.Box(0, 1, (self.max_degree,), np.int8),
        })
        self.act_space = spaces.Discrete(self.max_degree)
        self.deciding: tuple[int, ...] = ()  #: the UAVs at a decision point now
        self.nodes: dict[int, int] = {}  #: their junctions

    # the same space object each call (PettingZoo's convention)
    @functools.lru_cache(maxsize=None)  # noqa: B019 - one env object, few agents
    def observation_space(self, agent: str) -> gymnasium.Space:
        return self.obs_space

    @functools.lru_cache(maxsize=None)  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.Space:
        return self.act_space

    # ---------------------------------------------------------------- episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        if self.sim is not None:
            self.sim.close()
        if seed is not None:
            self.seed = int(seed)
        agent_seed = (options or {}).get("agent_seed", self.seed)
        self.sim = Simulation(self.scenario, self.seed, agent_seed, external_decisions=True)
        self.sim.reset()
        self.agents = list(self.possible_agents)
        self.pause(self.sim.decide() or ())
        cus = self.sim.trial.custody
        self.acquired = self.sim.record.acquisition is not None
        self.in_view = 0 if cus is None else cus.in_view
        return self.observations(), self.infos()

    def pause(self, deciding: tuple[int, ...]) -> None:
        """The UAVs deciding at this step and their junctions."""
        self.deciding = tuple(deciding)
        self.nodes = {int(i): int(self.sim.pending[i].node) for i in self.deciding}

    def step(self, actions: dict[str, int]):
        sim = self.sim
        if sim is None or not self.agents:
            raise RuntimeError("call reset() first (or again: the episode has ended)")
        for i in self.deciding:
            agent = self.possible_agents[i]
            if agent not in actions:
                raise ValueError(f"{agent} is at a junction and must act (see its action_mask)")
            out = self.net.out_edges(self.nodes[i])
            a = int(actions[agent])
            if not 0 <= a < len(out):
                raise ValueError(f"{agent}: action {a} is not one of the {len(out)} out-edges of its junction")
            if i in sim.pending:
                sim.give(i, out[a:a + 1])
            elif int(sim.state.paths[i][0]) != int(out[a]):  # a built-in policy decided it at this step
                k = int(np.flatnonzero(out == sim.state.paths[i][0])[0])
                raise ValueError(f"{agent} decided with its planner at this step (a policy's plan_pending): its "
                                 f"action must be {k}, the plan's first edge, not {a}")
        t0 = sim.state.t
        self.pause(sim.decide() or ())
        dt = sim.state.t - t0
        reward = self.step_reward(dt)  # (once a step: it counts what happened since the last)
        rewards = {a: reward for a in self.agents}
        ended = sim.done
        captured = ended and sim.status == "captured" and sim.scenario.sim.mission == "search"
        terminations = {a: captured for a in self.agents}  # (a track-mode episode always runs to its time limit)
        truncations = {a: ended and not captured for a in self.agents}
        obs, infos = self.observations(), self.infos()
        if ended:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def step_reward(self, dt: float) -> float:
        """Every agent's reward for a step of ``dt`` simulated seconds (see the package docstring): until the
        acquisition ``-time_penalty_per_s * dt``, at it ``+capture_bonus``; with ``reward="custody"``, after it
        ``+custody_reward_per_s`` times the seconds of the step's camera frames with the car in custody (the
        frames the summary's ``track.custody`` counts, each worth a camera period)."""
        acquired = self.sim.record.acquisition is not None
        new, self.acquired = acquired and not self.acquired, acquired
        if self.reward == "search" or not acquired or new:
            return -self.time_penalty_per_s * dt + (self.capture_bonus if new else 0.0)
        cus = self.sim.trial.custody
        held, self.in_view = cus.in_view - self.in_view, cus.in_view
        return self.custody_reward_per_s * held * cus.frame_dt

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # ------------------------------------------------------------- helpers
    def observations(self) -> dict[str, dict[str, np.ndarray]]:
        """Every agent's observation now (see the package docstring)."""
        sim, st = self.sim, self.sim.state
        xyz = st.uav_xyz.astype(np.float32)
        linked = in_range(st.uav_xyz[:, :2], sim.parts.comm_radius)
        pmf = st.pmf
        out = {}
        for i, agent in enumerate(self.possible_agents):
            mask = np.zeros(self.max_degree, dtype=np.int8)
            if i in self.nodes and i in self.deciding:
                mask[:len(self.net.out_edges(self.nodes[i]))] = 1
            out[agent] = {"pose": np.array([*xyz[i], st.uav_yaw[i]], dtype=np.float32),
                          "pmf": (np.zeros(self.net.n_edges, np.float32) if pmf is None
                                  else np.clip(pmf[i], 0.0, 1.0).astype(np.float32)),
                          "team_xyz": xyz.copy(), "team_in_range": linked[i].astype(np.int8), "action_mask": mask}
        return out

    def infos(self) -> dict[str, dict[str, Any]]:
        """Every agent's info now: whether it decides, the time, its junction."""
        t = self.sim.state.t
        return {a: {"deciding": i in self.deciding, "t": t, "node": self.nodes.get(i) if i in self.deciding else None}
                for i, a in enumerate(self.possible_agents)}


def parallel_env(scenario: Scenario | str | None = None, **options) -> CosimParallelEnv:
    """The PettingZoo ParallelEnv of ``scenario`` (a Scenario, a file, or None for the built-in lab grid).

    ``options``: ``overrides`` (``--set`` strings), ``time_penalty_per_s`` (1.0), ``capture_bonus`` (100.0),
    ``seed`` (the default seed of ``reset()``), ``reward`` (``"search"``, the default, or ``"custody"`` in a
    track-mode scenario) and ``custody_reward_per_s`` (1.0)."""
    return CosimParallelEnv(scenario, **options)
