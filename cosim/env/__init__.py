"""A PettingZoo ``ParallelEnv`` over the engine: learned or scripted policies choose the UAVs' next edges.

``cosim.env.parallel_env(scenario=None, **options)`` (needs the ``env`` extra: ``pip install
'cosim[env]'``). Filters, fusion, cameras, radio and SUMO run exactly as in ``cosim run``; only the next
edge of each UAV at a junction comes from outside. See docs/api.md (the env section).

- Agents ``uav_0 … uav_{U-1}``. A step ends at the next camera frame or when any UAV reaches a
  junction, whichever comes first, so every decision is taken at the tick the engine would take it.
- Action: ``Discrete(D)``, D the network's largest out-degree: the index of the next edge among the
  junction's out-edges (``net.out_edges(node)``, in that order). Only agents at a decision point act;
  ``observation["action_mask"]`` marks the valid indices (all zero for an agent not deciding), and the
  actions of the others are ignored (``infos[agent]["deciding"]`` says which). An invalid index at a
  decision point is a ``ValueError``.
- Observation (Dict): ``pose`` (x, y, z m, yaw rad), ``pmf`` (the agent's edge pmf; zeros when no
  filter runs), ``team_xyz`` (every UAV's position), ``team_in_range`` (team mates within the comm
  radius), ``action_mask``.
- Reward, every agent, every step: ``-time_penalty_per_s`` × the simulated seconds the step took, plus
  ``capture_bonus`` at acquisition. ``terminations`` at acquisition, ``truncations`` at
  ``sim.max_time_s``.
- ``reset(seed=s)`` sets the world seed and the agent seed to ``s`` (``options={"agent_seed": a}`` sets
  the second apart).
- libsumo runs one simulation per process: a second live env in one process is an error. Run several
  in subprocesses (one env per process, e.g. a vector env with subprocess workers).

``MIPolicy(env)`` and ``RandomPolicy(env)`` give the built-in planners' choices (each UAV's engine
planner with its own random stream and that tick's κ), so a learned policy can be compared with the
paper's on the same seeds.
"""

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

from cosim.config.scenario import Scenario, load_scenario
from cosim.engine import Simulation
from cosim.common.arrays import readonly
from cosim.engine.state import team_plan
from cosim.planning.base import TeamPlan
from cosim.world.cache import scenario_network
from cosim.world.network import load_network


class CosimParallelEnv(ParallelEnv):
    metadata = {"name": "cosim_search_v0", "render_modes": []}

    def __init__(self, scenario: Scenario | str | None = None, *, overrides: list[str] = (),
                 time_penalty_per_s: float = 1.0, capture_bonus: float = 100.0, seed: int = 0):
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, list(overrides))
        if isinstance(scenario, Scenario) and overrides:
            raise ValueError("give overrides with a scenario file or None, not with a Scenario object")
        self.scenario = sc
        self.time_penalty_per_s = float(time_penalty_per_s)
        self.capture_bonus = float(capture_bonus)
        self.possible_agents = [f"uav_{i}" for i in range(sc.agents.count)]
        self.agents: list[str] = []
        self.sim: Simulation | None = None
        self._seed = int(seed)
        self._net = load_network(scenario_network(sc))  # for the spaces (SUMO starts at reset)
        self.max_degree = int(max(1, np.diff(self._net.node_out_ptr).max()))
        U, E = sc.agents.count, self._net.n_edges
        big = np.float32(1e7)
        self._obs_space = spaces.Dict({
            "pose": spaces.Box(-big, big, (4,), np.float32),
            "pmf": spaces.Box(0.0, 1.0, (E,), np.float32),
            "team_xyz": spaces.Box(-big, big, (U, 3), np.float32),
            "team_in_range": spaces.MultiBinary(U),
            "action_mask": spaces.Box(0, 1, (self.max_degree,), np.int8),
        })
        self._act_space = spaces.Discrete(self.max_degree)

    # the same space object each call (PettingZoo's convention)
    @functools.lru_cache(maxsize=None)  # noqa: B019 - one env object, few agents
    def observation_space(self, agent: str) -> gymnasium.Space:
        return self._obs_space

    @functools.lru_cache(maxsize=None)  # noqa: B019
    def action_space(self, agent: str) -> gymnasium.Space:
        return self._act_space

    # ---------------------------------------------------------------- episode
    def reset(self, seed: int | None = None, options: dict | None = None):
        if self.sim is not None:
            self.sim.close()
        if seed is not None:
            self._seed = int(seed)
        agent_seed = (options or {}).get("agent_seed", self._seed)
        self.sim = Simulation(self.scenario, self._seed, agent_seed, external_decisions=True)
        self.sim.reset()
        self.agents = list(self.possible_agents)
        self.plans: dict[int, np.ndarray] = {}  #: whole plans a policy proposes for this step (see _BuiltinPolicy)
        self._t = 0.0
        self._deciding = self.sim.decide() or ()
        return self._observations(), self._infos()

    def step(self, actions: dict[str, int]):
        sim = self.sim
        if sim is None or not self.agents:
            raise RuntimeError("call reset() first (or again: the episode has ended)")
        for i in self._deciding:
            agent = self.possible_agents[i]
            if agent not in actions:
                raise ValueError(f"{agent} is at a junction and must act (see its action_mask)")
            out = sim.net.out_edges(int(sim.pending[i].node))
            a = int(actions[agent])
            if not 0 <= a < len(out):
                raise ValueError(f"{agent}: action {a} is not one of the {len(out)} out-edges of its junction")
            plan = self.plans.pop(i, None)  # a built-in policy's whole plan, when its first edge is the action
            sim.actions[i] = plan if plan is not None and len(plan) and plan[0] == out[a] else out[a:a + 1]
        self.plans.clear()
        t0 = sim.state.t
        self._deciding = sim.decide() or ()
        dt = sim.state.t - t0
        captured = sim.status == "captured"
        ended = sim.done
        reward = -self.time_penalty_per_s * dt + (self.capture_bonus if captured else 0.0)
        rewards = {a: reward for a in self.agents}
        terminations = {a: captured for a in self.agents}
        truncations = {a: ended and not captured for a in self.agents}
        obs, infos = self._observations(), self._infos()
        if ended:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # ------------------------------------------------------------- helpers
    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        sim, st = self.sim, self.sim.state
        xyz = st.uav_xyz.astype(np.float32)
        in_range = self._in_range()
        pmf = st.pmf
        out = {}
        for i, agent in enumerate(self.possible_agents):
            mask = np.zeros(self.max_degree, dtype=np.int8)
            if i in sim.pending:
                mask[:len(sim.net.out_edges(int(sim.pending[i].node)))] = 1
            out[agent] = {"pose": np.array([*xyz[i], st.uav_yaw[i]], dtype=np.float32),
                          "pmf": (np.zeros(sim.net.n_edges, np.float32) if pmf is None
                                  else np.clip(pmf[i], 0.0, 1.0).astype(np.float32)),
                          "team_xyz": xyz.copy(), "team_in_range": in_range[i].astype(np.int8), "action_mask": mask}
        return out

    def _in_range(self) -> np.ndarray:
        from cosim.agents.radio import in_range

        return in_range(self.sim.state.uav_xyz[:, :2], self.sim.parts.comm_radius)

    def _infos(self) -> dict[str, dict[str, Any]]:
        sim = self.sim
        return {a: {"deciding": i in sim.pending, "t": sim.state.t,
                    "node": int(sim.pending[i].node) if i in sim.pending else None}
                for i, a in enumerate(self.possible_agents)}


def parallel_env(scenario: Scenario | str | None = None, **options) -> CosimParallelEnv:
    """The PettingZoo ParallelEnv of ``scenario`` (a Scenario, a file, or None for the built-in lab grid).

    ``options``: ``overrides`` (``--set`` strings), ``time_penalty_per_s`` (1.0), ``capture_bonus`` (100.0),
    ``seed`` (the default seed of ``reset()``)."""
    return CosimParallelEnv(scenario, **options)


class _BuiltinPolicy:
    """The engine's own planner of each UAV, asked at the env's decision points. A subclass that names a
    ``kind`` needs the scenario's ``planner.kind`` to be it."""

    kind: str | None = None

    def __init__(self, env: CosimParallelEnv):
        if self.kind is not None and env.scenario.planner.kind != self.kind:
            raise ValueError(f"{type(self).__name__} needs planner.kind = {self.kind!r} in the env's scenario, got "
                             f"{env.scenario.planner.kind!r}")
        self.env = env

    def __call__(self, observations=None) -> dict[str, int]:
        sim = self.env.sim
        acts = {}
        team, ts, tick = sim.parts.team, sim.team_state, sim.tick
        decided: dict[int, np.ndarray] = {}

        def plan_of(j: int) -> TeamPlan:  # a mate that decided in this call: the plan it just made
            if j in decided:
                return TeamPlan(j, tick * sim.dt, readonly(np.asarray(decided[j], dtype=np.int64)), 0.0)
            return team_plan(sim, j)

        for i in sorted(sim.pending):  # in id order, as cosim run plans (planner.team = "sequential" reads it)
            view = sim.pending[i]
            ts.before_plan(i, tick, team.xy, sim.parts.comm_radius, plan_of)
            path = np.asarray(sim.planners[i].plan(view))
            decided[i] = path
            self.env.plans[i] = path  # the whole plan, as cosim run flies and broadcasts it
            ts.planned(i, tick)
            out = sim.net.out_edges(int(view.node))
            acts[self.env.possible_agents[i]] = int(np.flatnonzero(out == path[0])[0])
        return acts


class MIPolicy(_BuiltinPolicy):
    """The paper's planner for every UAV: the env then reproduces ``cosim run`` with ``planner.kind = "mi"``
    (the scenario's planner must be ``mi``)."""

    kind = "mi"


class EIGPolicy(_BuiltinPolicy):
    """The expected-information planner for every UAV (the scenario's planner must be ``eig``)."""

    kind = "eig"


class RandomPolicy(_BuiltinPolicy):
    """The random-walk baseline for every UAV (the scenario's planner must be ``random``)."""

    kind = "random"


class PlannerPolicy(_BuiltinPolicy):
    """The scenario's own planner (``planner.kind``: ``mi``, ``eig``, ``random`` or yours) for every UAV: the
    env then reproduces ``cosim run`` with that scenario."""


__all__ = ["CosimParallelEnv", "parallel_env", "MIPolicy", "EIGPolicy", "PlannerPolicy", "RandomPolicy"]
