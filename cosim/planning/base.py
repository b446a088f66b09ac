"""What a planner is: the :class:`Planner` base class, the read-only :class:`PlanView` it decides from,
the :class:`PlannerContext` it is built with, and the registry of named planners.

A UAV asks its planner for a new path each time it reaches a junction (the end of an edge). The
planner sees only what that UAV knows: its own belief (edge pmf), its pose, the team mates it knows of
(by radio or seen within the collision radius) and their planned paths, the network, C_opt and the
collision mask κ of eq. 38. It returns a chain of directed edges starting at the UAV's junction.

Register your own with ``PLANNERS.register("name", MyPlanner)`` or name it in a scenario as
``planner.kind = "my_module:MyPlanner"`` (see docs/api.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np

from cosim.agents.sensor import Sensor
from cosim.common.registry import Registry
from cosim.world.network import RoadNetwork


@dataclass(frozen=True)
class PlannerContext:
    """What a planner is built with: fixed for the trial. Its own settings (the keys its ``Settings`` dataclass
    declares in ``[planner]``) come as ``settings``. ``sensor`` is the cameras' detector
    (:class:`~cosim.agents.sensor.Sensor`): a planner that weighs looks asks it for the rates, C_opt or the
    expected information at the camera's height (``view.xyz[2]``; ``view.c_opt`` is its C_opt there);
    ``alpha``, ``beta`` and ``c_opt`` are its values at the cruise altitude ``altitude_m``."""

    net: RoadNetwork
    uav: int  #: this planner's UAV id
    n_uavs: int
    rng: np.random.Generator  #: this UAV's planner stream (its own, independent of every other)
    alpha: float  #: camera false-positive rate (the sensor's at cruise altitude)
    beta: float  #: camera false-negative rate (the sensor's at cruise altitude)
    c_opt: float  #: eq. 35-36 for (alpha, beta)
    horizon_edges: int  #: planner.horizon_edges
    collision_radius_m: float  #: r_c
    comm_radius_m: float  #: r_d
    settings: Any = None  #: the planner's own settings (an instance of its ``Settings``), or None
    speed_mps: float = 20.0  #: the UAVs' speed (agents.speed_mps)
    frame_period_s: float = 0.25  #: time between two camera frames (1 / camera.rate_hz)
    half_along_m: float = 9.4  #: half size of the footprint at cruise altitude, along the heading
    half_across_m: float = 12.5  #: ... and across it
    target_max_speed_mps: float = 8.0  #: the target's top speed (target.max_speed_mps; known to the filters)
    speed_noise_mps: float = 1.0  #: the filters' speed random walk (filter.speed_noise_mps)
    team: str = "independent"  #: planner.team (:mod:`cosim.planning.team`)
    scenario: Any = None  #: the whole (validated) Scenario; a planner should not need it
    sensor: Sensor | None = None  #: the cameras' detector (None only for a context made by hand: then α, β constant)
    altitude_m: float = 20.0  #: the UAVs' cruise altitude (agents.altitude_m)

    @property
    def coordinate(self) -> bool:
        """Team mates send their plans (``planner.team = "sequential"``; ``PlanView.team_plans``)."""
        return self.team == "sequential"


class Plan(NamedTuple):
    """A planner's answer with more than edges (a planner may also return the edges alone, an int array).

    ``edges``: the chain to fly. At a junction it starts there, as a plain path does; it may also start with the
    UAV's current edge (it goes on along it: at a junction, to hover at its end), or on a two-way street with
    that edge's reverse (it turns round where it is), or, in the middle of an edge, at the junction ahead (it
    finishes the edge first). ``speed_mps``: the UAV's speed along it (at most ``agents.speed_mps``, the default;
    0 hovers). ``hold_s``: hover over the point this many metres along ``edges[0]`` once there, never flying past
    it. ``replan_s``: ask this planner again after that long, also in the middle of an edge (``view.at_junction``
    is then False); None: at the next junction, as always. A plan that holds must give ``replan_s``.
    ``fly_to``: instead of edges (give none), fly straight to this junction, over the roofs, and decide there;
    ``over``: instead of edges, fly straight to the point (x, y), m, and hover over it (needs ``replan_s``). Off the
    road graph a UAV's view has ``edge`` -1, ``at_junction`` False and ``node`` the junction nearest its goal."""

    edges: np.ndarray
    speed_mps: float | None = None
    hold_s: float | None = None
    replan_s: float | None = None
    fly_to: int | None = None
    over: tuple[float, float] | None = None


class ParticleView(NamedTuple):
    """One UAV's particles (read-only views): edge, s (m along it), v (m/s), normalised weight w."""

    edge: np.ndarray
    s: np.ndarray
    v: np.ndarray
    w: np.ndarray


@dataclass(frozen=True)
class TeamPlan:
    """A team mate's plan as a UAV received it (``planner.coordinate``): at time ``t`` the sender was ``s``
    metres along ``edges[0]`` and meant to fly on along ``edges``."""

    sender: int
    t: float
    edges: np.ndarray  #: int64: the sender's edge at ``t``, then the rest of its plan
    s: float

    def now(self, t: float, speed_mps: float, net: RoadNetwork) -> tuple[np.ndarray, float]:
        """Where the sender is at ``t``, flying at ``speed_mps``: (the edges still ahead, metres along the first);
        empty when it has flown past the plan's end."""
        d = self.s + speed_mps * max(t - self.t, 0.0)
        for k, e in enumerate(self.edges):
            L = float(net.length[e])
            if d < L:
                return self.edges[k:], d
            d -= L
        return self.edges[:0], 0.0


class PlanView:
    """What UAV ``uav`` knows when it reaches junction ``node`` at time ``t`` (read-only views).

    ``kappa`` and ``team_paths`` are computed on first access (a planner that ignores them costs nothing).
    """

    def __init__(self, *, uav: int, t: float, node: int, net: RoadNetwork, c_opt: float, pmf: np.ndarray | None,
                 xyz: np.ndarray, yaw: float, team_xyz: np.ndarray, known: np.ndarray,
                 kappa: Callable[[], np.ndarray], team_paths: Callable[[], dict[int, np.ndarray]],
                 particles: Callable[[], ParticleView | None] = lambda: None,
                 team_plans: Callable[[], dict[int, TeamPlan]] = dict, next_frame_s: float = 0.0,
                 team: Callable[[], Any] = lambda: None, edge: int = -1, s: float = 0.0, at_junction: bool = True):
        self.uav = uav
        self.t = t
        self.node = node  #: the junction the UAV is at, or (``at_junction`` False) the one at the end of its edge
        self.edge = edge  #: the edge the UAV is on (-1 before its first), and how far along it, m
        self.s = s
        #: the UAV reached the end of its edge (a junction decision); False: its plan's ``replan_s`` ran out mid-edge
        self.at_junction = at_junction
        self.net = net
        self.c_opt = c_opt  #: C_opt (eq. 35-36) of the UAV's camera at its height now (the sensor's)
        self.pmf = pmf  #: float (E,) the UAV's own edge pmf, or None when no filter runs
        self.xyz = xyz  #: (3,) the UAV's position
        self.yaw = yaw  #: heading, rad
        self.team_xyz = team_xyz  #: (U, 3) every UAV's position (use ``known`` for what this UAV knows)
        self.known = known  #: bool (U,): team mates this UAV knows of (in radio range or within r_c)
        self.next_frame_s = next_frame_s  #: time from now to the next camera frame, s
        self._kappa = kappa
        self._team_paths = team_paths
        self._particles = particles
        self._team_plans = team_plans
        self._team = team

    @cached_property
    def kappa(self) -> np.ndarray:
        """bool (E,): edges within r_c of a known team mate (the collision mask of eq. 38)."""
        return self._kappa()

    @cached_property
    def team_paths(self) -> dict[int, np.ndarray]:
        """Known team mates' planned edges (the rest of their current plans), by UAV id."""
        return self._team_paths()

    @cached_property
    def particles(self) -> ParticleView | None:
        """This UAV's own particles, or None when no filter runs."""
        return self._particles()

    @cached_property
    def team(self):
        """What this UAV knows of its team for coordination (:class:`cosim.planning.team.TeamView`: the mode, the
        latest team mates' poses, its own cell under ``"partition"``), or None outside a trial."""
        return self._team()

    @cached_property
    def team_plans(self) -> dict[int, TeamPlan]:
        """The latest plan received from each team mate by radio (``planner.coordinate``; else empty), with
        the plans made at this tick by lower-id UAVs in radio range."""
        return self._team_plans()


class Planner:
    """Base class of planners: one object per UAV, built with a :class:`PlannerContext`.

    Subclasses override :meth:`plan`. ``uses_belief = False`` tells the engine that the planner ignores
    ``view.pmf``: when no UAV's planner uses it, no filter and no fusion run (as for the random baselines).
    A planner with settings of its own declares them as a dataclass ``Settings`` (its fields are keys of
    ``[planner]``, validated at load: :mod:`cosim.common.settings`) and reads them from ``ctx.settings``.
    """

    uses_belief: bool = True
    Settings: type | None = None

    def __init__(self, ctx: PlannerContext):
        self.ctx = ctx
        self.net = ctx.net
        self.rng = ctx.rng

    def plan(self, view: PlanView) -> np.ndarray:
        """The next edges (int32, a chain of directed edges starting at ``view.node``)."""
        raise NotImplementedError


def _check_planner(obj) -> None:
    if not (isinstance(obj, type) and issubclass(obj, Planner)) and not callable(obj):
        raise TypeError("expected a Planner subclass (or a callable taking a PlannerContext)")


#: planners by name (``planner.kind``)
PLANNERS: Registry[type[Planner]] = Registry("planner", "planner.kind", _check_planner)
