"""A planner of your own, for ``planner.kind = "my_planners:GreedyMass"`` in a scenario or a sweep.

cosim imports this module from the scenario's (or sweep's) folder, builds one ``GreedyMass`` per UAV
with a :class:`cosim.PlannerContext`, and asks it for a path at every junction with a read-only
:class:`cosim.PlanView`. See docs/api.md.
"""

from __future__ import annotations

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
