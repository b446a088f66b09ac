"""Planners of your own, for ``planner.kind = "my_planners:GreedyMass"`` (or ``"my_planners:PeakSeeker"``) in a
scenario or a sweep.

cosim imports this module from the scenario's (or sweep's) folder, builds one planner per UAV with a
:class:`cosim.PlannerContext` when the trial is set up, and asks it for a path at every junction with a
read-only :class:`cosim.PlanView`; the UAV flies the path's first edge and asks again at its end (its team mates
see the rest of the path). See docs/api.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import cosim


class GreedyMass(cosim.Planner):
    """One edge at a time: the out-edge of the junction with the most belief mass, avoiding team mates.

    Ties (e.g. all-zero mass) are broken at random with the UAV's own planner stream, so the choice is
    reproducible from the agent seed.
    """

    uses_belief = True  # the engine runs the filters and fusion for it

    def plan(self, view: cosim.PlanView) -> np.ndarray:
        out = self.net.out_edges(view.node)
        score = view.pmf[out] - 10.0 * view.kappa[out]  # κ of eq. 38: keep away from known team mates
        best = np.flatnonzero(score >= score.max() - 1e-12)
        return out[[best[int(self.rng.integers(len(best)))]]].astype(np.int32)


class PeakSeeker(cosim.Planner):
    """The shortest path to the edge with the most belief mass within ``horizon_m`` of flying, team mates'
    edges (κ of eq. 38) weighed down by ``avoid_weight``; asked again at every junction, so the goal can change
    as the belief does. Its settings are keys of ``[planner]``: ``planner.horizon_m``, ``planner.avoid_weight``."""

    uses_belief = True

    @dataclass(frozen=True)
    class Settings:
        horizon_m: float = 300.0  # planner.horizon_m: goal edges start at most this far away (flying, m)
        avoid_weight: float = 10.0  # planner.avoid_weight: κ's weight against an edge's mass

        def problems(self):  # checked once when the scenario loads: exit 2 naming the key
            if self.horizon_m <= 0:
                yield "horizon_m", f"must be > 0, got {self.horizon_m:g}"
            if self.avoid_weight < 0:
                yield "avoid_weight", f"must be >= 0, got {self.avoid_weight:g}"

    def __init__(self, ctx: cosim.PlannerContext):
        super().__init__(ctx)  # sets self.ctx, self.net, self.rng: call it first
        self.settings = ctx.settings  # this planner's Settings, checked at load
        self.goals: list[int] = []  # per-trial state of your own: one planner per UAV per trial

    def plan(self, view: cosim.PlanView) -> np.ndarray:
        net, st = self.net, self.settings
        near = net.shortest_path_lengths(view.node)[net.from_node] <= st.horizon_m  # edges whose start is in reach
        score = np.where(near, view.pmf - st.avoid_weight * view.kappa, -np.inf)
        best = np.flatnonzero(score >= score.max() - 1e-12)
        goal = int(best[int(self.rng.integers(len(best)))])  # ties at random from this UAV's own stream
        self.goals.append(goal)
        to_goal = net.shortest_path(view.node, int(net.from_node[goal]))  # empty when the goal starts here
        return np.append(to_goal, goal).astype(np.int32)
