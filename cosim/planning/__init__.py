"""Planning: where each UAV flies next (paper §4).

:class:`Planner` is the base class (:mod:`cosim.planning.base`); the built-ins are registered in
:data:`PLANNERS` as ``"mi"`` (the paper's information planner, :mod:`cosim.planning.mi`) and
``"eig"`` (the expected information of the frames along a path, :mod:`cosim.planning.eig`) and
``"random"`` / ``"random_goal"`` (the naive baseline, :mod:`cosim.planning.baselines`).
"""

from __future__ import annotations

import numpy as np

from cosim.planning.base import PLANNERS, ParticleView, Planner, PlannerContext, PlanView, TeamPlan
from cosim.planning.baselines import RandomGoalPlanner, RandomWalkPlanner
from cosim.planning.eig import EIGPlanner
from cosim.planning.mi import EDGE_TARGETS, MIPlanner, best_path, binary_mi, c_opt, edge_costs
from cosim.world.network import RoadNetwork

PLANNERS.register("mi", MIPlanner)
PLANNERS.register("eig", EIGPlanner)
PLANNERS.register("random", RandomWalkPlanner)
PLANNERS.register("random_goal", RandomGoalPlanner)


def make_planner(kind: str, net: RoadNetwork, *, alpha: float, beta: float, rng: np.random.Generator,
                 horizon_edges: int = 3, edge_target: str = "edge", collision_cost: float = 10.0,
                 uav: int = 0, n_uavs: int = 1, collision_radius_m: float = 0.0, comm_radius_m: float = 0.0,
                 scenario=None, base_dir: str | None = None) -> Planner:
    """Build the planner ``kind`` (a registered name or ``"module:attr"``) for one UAV.

    The engine builds its planners this way; α and β are the camera's (no default here: the camera
    model in :mod:`cosim.agents.camera` holds the only defaults).

    Raises
    ------
    UserError
        For an unknown ``kind``.
    ValueError
        For an invalid ``edge_target``, α, β or horizon.
    """
    if edge_target not in EDGE_TARGETS:
        raise ValueError(f"unknown edge_target {edge_target!r}; expected one of {EDGE_TARGETS}")
    factory = PLANNERS.resolve(kind, base_dir=base_dir, file=getattr(scenario, "source", None))
    ctx = PlannerContext(net=net, uav=int(uav), n_uavs=int(n_uavs), rng=rng, alpha=float(alpha), beta=float(beta),
                         c_opt=c_opt(alpha, beta), horizon_edges=int(horizon_edges), edge_target=edge_target,
                         collision_cost=float(collision_cost), collision_radius_m=float(collision_radius_m),
                         comm_radius_m=float(comm_radius_m), scenario=scenario)
    planner = factory(ctx)
    if not isinstance(planner, Planner):
        raise TypeError(f"planner {kind!r} built a {type(planner).__name__}, not a cosim Planner")
    return planner


__all__ = ["PLANNERS", "Planner", "PlannerContext", "PlanView", "ParticleView", "TeamPlan", "MIPlanner", "EIGPlanner", "RandomWalkPlanner",
           "RandomGoalPlanner", "make_planner", "c_opt", "binary_mi", "edge_costs", "best_path", "EDGE_TARGETS"]
