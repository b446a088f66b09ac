"""What a running trial shows: read-only views of its state, valid until the next step, for users, observers
and planners (:func:`plan_view`: what one UAV knows when it plans).

:class:`State` views the :class:`~cosim.engine.trial.Trial` of a simulation (``sim.state``); :func:`plan_view`,
:func:`team_plan` and :func:`known_to` read a trial directly (the loop calls them).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from cosim.common.arrays import frozen, readonly  # noqa: F401 - re-exported

from cosim.agents.camera import footprint_corners
from cosim.engine.record import Event  # noqa: F401 - re-exported
from cosim.planning.base import ParticleView, PlanView, TeamPlan

if TYPE_CHECKING:  # pragma: no cover
    from cosim.belief.rules import CameraFrame, Messages
    from cosim.world.buildings import Buildings
    from cosim.world.traffic import TargetPose

#: the :class:`~cosim.engine.trial.Trial` these views read (named without importing it: the trial imports this)
Trial = Any


class Particles(NamedTuple):
    """Every UAV's particles, ``(U, N)`` each: edge index, metres along the edge, speed m/s, weight; with
    ``filter.motion = "destinations"`` also each particle's destination edge (else None)."""

    edge: np.ndarray
    s: np.ndarray
    v: np.ndarray
    w: np.ndarray
    dest: np.ndarray | None = None


class State:
    """Read-only views of a :class:`~cosim.engine.simulation.Simulation`'s trial (``sim.state``).

    Arrays are views of the engine's own (``writeable=False``): valid until the next ``step``; copy what
    you keep.
    """

    def __init__(self, sim: Any):
        self._owner = sim  # the Simulation: its trial exists once it is set up

    @property
    def _sim(self) -> "Trial":
        return self._owner.trial

    @property
    def status(self) -> str | None:
        return self._owner.status

    @property
    def tick(self) -> int:
        return self._owner.tick

    @property
    def n_uavs(self) -> int:
        return self._owner.scenario.agents.count

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.tick * self._owner.scenario.sim.dt

    @property
    def target(self) -> "TargetPose":
        """The target's pose: x, y (network metres), heading (rad), edge, s (m along it), speed (m/s)."""
        return self._sim.pose

    @property
    def target_edge(self) -> int:
        return int(self._sim.pose.edge)

    @property
    def target_route(self) -> np.ndarray:
        """int32 edge indices of the target's route from the edge it is on to its current destination, both
        included (``target.behaviour = "trips"``); under ``random_turns``, the turns drawn ahead of it."""
        return readonly(self._sim.parts.traffic.target_route())

    @property
    def target_destination(self) -> int:
        """The edge index of the target's current destination (``trips``), or -1 (``random_turns``)."""
        return int(self._sim.parts.traffic.destination)

    @property
    def uav_xyz(self) -> np.ndarray:
        """(U, 3) positions, network metres (z: altitude)."""
        return readonly(self._sim.parts.team.xyz)

    @property
    def uav_yaw(self) -> np.ndarray:
        """(U,) headings, rad."""
        return readonly(self._sim.parts.team.yaw)

    @property
    def footprints(self) -> np.ndarray:
        """(U, 4, 2) the corners of each UAV's camera footprint now (at its altitude and heading), m."""
        p = self._sim.parts
        xyz = p.team.xyz
        return footprint_corners(xyz[:, :2], p.team.yaw, xyz[:, 2], p.cameras.fov_deg)

    @property
    def paths(self) -> list[np.ndarray]:
        """Each UAV's current edge and the rest of its plan."""
        team = self._sim.parts.team
        return [readonly(np.asarray(team.planned_edges(i), dtype=np.int64)) for i in range(team.U)]

    @property
    def links(self) -> list[tuple[int, int]]:
        """The UAV pairs (i < j) whose radios reach each other now (within the radius; with the obstacle radio,
        also through the buildings)."""
        p = self._sim.parts
        return p.radio.links(p.team.xyz)

    @property
    def link_margin_db(self) -> np.ndarray | None:
        """(U, U) received power above the radio's threshold at the last comms tick, dB (the obstacle radio;
        else None)."""
        m = self._sim.parts.radio.margin
        return None if m is None else readonly(m)

    @property
    def pmf(self) -> np.ndarray | None:
        """(U, E) each UAV's edge pmf (eq. 6), or None when no filter runs."""
        p = self._sim.parts.backend.edge_pmf
        return None if p is None else readonly(p)

    @property
    def bin_pmf(self) -> np.ndarray | None:
        """(U, B) each UAV's pmf over the belief's cells (:attr:`bins`): the edge pmf, or with ``comms.bins_m``
        the sub-edge bins' (what messages carry and rules fuse); None when no filter runs."""
        p = self._sim.parts.backend.pmf
        return None if p is None else readonly(p)

    @property
    def bins(self):
        """The belief's cells (:class:`cosim.belief.bins.Bins`), or None when no filter runs."""
        b = self._sim.parts.backend.bank
        return None if b is None else b.bins

    @property
    def particles(self) -> Particles | None:
        """Every UAV's particle arrays, or None when no filter runs."""
        b = self._sim.parts.backend.bank
        if b is None:
            return None
        dest = None if b.next_hop is None else readonly(b.next_hop.dest[b.dest])  # (index -> edge: a copy)
        return Particles(readonly(b.edge), readonly(b.s), readonly(b.v), readonly(b.w), dest)

    @property
    def buildings(self) -> "Buildings | None":
        """The city's buildings, when the trial uses them (camera occlusion or the obstacle radio)."""
        return self._sim.parts.buildings

    @property
    def visible_road(self) -> np.ndarray | None:
        """(U,) road under each footprint the camera saw at the last frame, m (camera occlusion; else None)."""
        return None if self._sim.parts.occlusion is None else readonly(self._sim.record.visible_now)

    @property
    def in_footprint(self) -> np.ndarray:
        """bool (U,): the target was inside each UAV's footprint at the last camera frame (ground truth)."""
        return readonly(self._sim.in_footprint)

    @property
    def frame(self) -> "CameraFrame | None":
        """The last camera frame (detections, footprints, likelihood factors)."""
        return self._sim.frame

    @property
    def messages(self) -> "Messages | None":
        """The messages delivered at the last comms tick that delivered any."""
        return self._sim.messages

    @property
    def events(self) -> tuple[Event, ...]:
        """Detections, false positives and the acquisition so far, in order."""
        return tuple(self._sim.record.events)


def known_to(sim: "Trial", i: int) -> np.ndarray:
    """bool (U,): the team mates UAV ``i`` knows of now: within the comm radius, or within r_c (seen)."""
    team = sim.parts.team
    xy = team.xy
    d = np.hypot(xy[:, 0] - xy[i, 0], xy[:, 1] - xy[i, 1])
    known = d <= max(sim.parts.comm_radius, team.r_c)
    known[i] = False
    return known


def team_plan(sim: "Trial", j: int) -> TeamPlan:
    """UAV ``j``'s plan as its message carries it now."""
    team = sim.parts.team
    edges = readonly(np.asarray(team.planned_edges(j), dtype=np.int64))
    return TeamPlan(j, sim.tick * sim.dt, edges, float(team.s[j]) if team.edge[j] >= 0 else 0.0)


def plan_view(sim: "Trial", i: int) -> PlanView:
    """What UAV ``i`` knows now (read-only views; κ, team mates' paths and particles on first access)."""
    p = sim.parts
    team, bank, net = p.team, p.backend.bank, sim.net
    known = known_to(sim, i)

    def kappa() -> np.ndarray:  # edges within r_c of the team mates it knows of (eq. 38)
        if not known.any() or team.r_c <= 0:
            return readonly(np.zeros(net.n_edges, dtype=bool))
        return readonly(net.edges_near(team.xy[known], team.r_c))

    particles = (lambda: None) if bank is None else (lambda: ParticleView(
        readonly(bank.edge[i]), readonly(bank.s[i]), readonly(bank.v[i]), readonly(bank.w[i])))
    pmf = p.backend.edge_pmf
    return PlanView(uav=i, t=sim.tick * sim.dt, node=int(team.node[i]), net=net,
                    c_opt=p.c_opt if p.sensor is None else p.sensor.c_opt(float(team.xyz[i, 2])),
                    pmf=None if pmf is None else readonly(pmf[i]), xyz=readonly(team.xyz[i]), yaw=float(team.yaw[i]),
                    team_xyz=readonly(team.xyz), known=readonly(known), kappa=kappa,
                    team_paths=lambda: {int(j): readonly(np.asarray(team.planned_edges(int(j)), dtype=np.int64))
                                        for j in np.flatnonzero(known)},
                    particles=particles, team_plans=lambda: sim.team_state.received(i), team=lambda: sim.team_state.view(i, net, team.xyz[i]),
                    next_frame_s=(-sim.tick % sim.cam_period) * sim.dt, edge=int(team.edge[i]), s=float(team.s[i]),
                    at_junction=team.at_junction(i))
