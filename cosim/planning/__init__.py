"""Planning: where each UAV flies next (paper §4).

:class:`Planner` is the base class (:mod:`cosim.planning.base`); the built-ins are registered in
:data:`PLANNERS` as ``"mi"`` (the paper's information planner, :mod:`cosim.planning.mi`) and
``"eig"`` (the expected information of the frames along a path, :mod:`cosim.planning.eig`) and
``"random"`` / ``"random_goal"`` (the naive baseline, :mod:`cosim.planning.baselines`).
"""

from __future__ import annotations

import numpy as np

from cosim.agents.sensor import BinarySensor, Sensor, binary_mi, c_opt
from cosim.planning.base import PLANNERS, ParticleView, Plan, Planner, PlannerContext, PlanView, TeamPlan
from cosim.planning.baselines import RandomGoalPlanner, RandomWalkPlanner
from cosim.planning.eig import EIGPlanner
from cosim.planning.follow import FollowPlanner
from cosim.planning.mi import EDGE_TARGETS, MIPlanner, best_path, edge_costs
from cosim.world.network import RoadNetwork

PLANNERS.register("mi", MIPlanner)
PLANNERS.register("eig", EIGPlanner)
PLANNERS.register("random", RandomWalkPlanner)
PLANNERS.register("random_goal", RandomGoalPlanner)
PLANNERS.register("follow", FollowPlanner)


def make_planner(kind: str, net: RoadNetwork, *, alpha: float, beta: float, rng: np.random.Generator,
                 horizon_edges: int = 3, settings=None, uav: int = 0, n_uavs: int = 1, collision_radius_m: float = 0.0,
                 comm_radius_m: float = 0.0, scenario=None, base_dir: str | None = None, sensor: Sensor | None = None,
                 **context) -> Planner:
    """Build the planner ``kind`` (a registered name or ``"module:attr"``) for one UAV.

    The engine builds its planners this way (:mod:`cosim.engine.build`); α and β are the camera's (no default
    here: :mod:`cosim.agents.sensor` holds the only defaults), ``sensor`` its detector (default: the constant-rate
    :class:`~cosim.agents.sensor.BinarySensor` of α and β; the context's α, β and C_opt are then the sensor's at
    ``altitude_m``, a context field). ``settings``: the planner's ``Settings`` (an
    instance, or a mapping of its keys, checked here; None: its defaults); ``context``: further
    :class:`PlannerContext` fields (``speed_mps``, ``frame_period_s``, ``half_along_m``...) or, for
    convenience, keys of the planner's settings (``edge_target="path"``).

    Raises
    ------
    UserError
        For an unknown ``kind`` or a bad setting.
    ValueError
        For an invalid α, β or horizon.
    """
    from dataclasses import fields

    from cosim.common.settings import make_settings, setting_names

    file = getattr(scenario, "source", None)
    factory = PLANNERS.resolve(kind, base_dir=base_dir, file=file)
    ctx_fields = {f.name for f in fields(PlannerContext)}
    own = {k: context.pop(k) for k in list(context) if k in setting_names(factory)}
    unknown = sorted(set(context) - ctx_fields)
    if unknown:
        raise TypeError(f"make_planner: unknown arguments {unknown} (neither PlannerContext fields nor settings "
                        f"of planner {kind!r})")
    if settings is None or isinstance(settings, dict):
        settings = make_settings(factory, {**(settings or {}), **own}, section="planner", file=file)
    if sensor is None:
        sensor = BinarySensor(float(alpha), float(beta))
    alt = float(context.get("altitude_m", PlannerContext.altitude_m))
    alpha, beta = sensor.rates_at(alt)
    ctx = PlannerContext(net=net, uav=int(uav), n_uavs=int(n_uavs), rng=rng, alpha=float(alpha), beta=float(beta),
                         c_opt=sensor.c_opt(alt), sensor=sensor, horizon_edges=int(horizon_edges),
                         collision_radius_m=float(collision_radius_m), comm_radius_m=float(comm_radius_m),
                         settings=settings, scenario=scenario, **context)
    planner = factory(ctx)
    if not isinstance(planner, Planner):
        raise TypeError(f"planner {kind!r} built a {type(planner).__name__}, not a cosim Planner")
    return planner


__all__ = ["PLANNERS", "Planner", "PlannerContext", "PlanView", "ParticleView", "Plan", "TeamPlan", "MIPlanner", "EIGPlanner", "FollowPlanner", "RandomWalkPlanner",
           "RandomGoalPlanner", "make_planner", "c_opt", "binary_mi", "edge_costs", "best_path", "EDGE_TARGETS"]
