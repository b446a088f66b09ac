"""Policies that give the env's agents the engine's own planners' choices (:class:`PlannerPolicy` and its named
forms), so a learned policy can be compared with the paper's on the same seeds."""

from __future__ import annotations

import numpy as np

from cosim.env.parallel import CosimParallelEnv
from cosim.planning.base import Plan


class PlannerPolicy:
    """The scenario's own planner (``planner.kind``: ``mi``, ``eig``, ``random`` or yours) for every deciding UAV
    (or those of ``agents``): the env then reproduces ``cosim run`` with that scenario. A subclass that names a
    ``kind`` needs the scenario's ``planner.kind`` to be it.

    Called at a step, it has each deciding UAV decide with its planner through the engine's own decision
    (``Simulation.plan_pending``: in id order, as ``cosim run`` decides, each UAV then flying and broadcasting
    its whole plan) and returns the plans' first edges as the agents' actions."""

    kind: str | None = None

    def __init__(self, env: CosimParallelEnv, agents: list[str] | None = None):
        if self.kind is not None and env.scenario.planner.kind != self.kind:
            raise ValueError(f"{type(self).__name__} needs planner.kind = {self.kind!r} in the env's scenario, got "
                             f"{env.scenario.planner.kind!r}")
        self.env = env
        self.agents = None if agents is None else set(agents)  #: the agents it decides for (None: all)

    def __call__(self, observations=None) -> dict[str, int]:
        env = self.env
        sim = env.sim
        acts = {}
        for i in sorted(sim.pending):
            agent = env.possible_agents[i]
            if self.agents is not None and agent not in self.agents:
                continue
            out = env.net.out_edges(env.nodes[i])
            plan = sim.plan_pending(i)
            if isinstance(plan, Plan):
                if any(getattr(plan, k) is not None for k in ("speed_mps", "hold_s", "replan_s", "fly_to", "over")) \
                        or len(plan.edges) == 0:
                    raise ValueError(f"planner {env.scenario.planner.kind!r} of {agent} answered with a plan the env's "
                                     "actions (an out-edge at a junction) cannot express (a speed, hovering, a "
                                     "replan time or straight flight): run it with cosim run or the Simulation API")
                plan = plan.edges
            path = np.asarray(plan)
            acts[agent] = int(np.flatnonzero(out == path[0])[0])
        return acts


class MIPolicy(PlannerPolicy):
    """The paper's planner for every UAV: the env then reproduces ``cosim run`` with ``planner.kind = "mi"``
    (the scenario's planner must be ``mi``)."""

    kind = "mi"


class EIGPolicy(PlannerPolicy):
    """The expected-information planner for every UAV (the scenario's planner must be ``eig``)."""

    kind = "eig"


class RandomPolicy(PlannerPolicy):
    """The random-walk baseline for every UAV (the scenario's planner must be ``random``)."""

    kind = "random"
