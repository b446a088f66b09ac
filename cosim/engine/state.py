"""What a running trial shows: read-only views of its state, valid until the next step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from cosim.belief.rules import CameraFrame, Messages
    from cosim.engine.simulation import Simulation
    from cosim.world.traffic import TargetPose


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (``writeable=False``; the data is shared, not copied)."""
    v = np.asarray(a).view()
    v.flags.writeable = False
    return v


def frozen(a: np.ndarray) -> np.ndarray:
    """``a`` itself, made read-only: for an array the caller has just made and hands out (no view needed)."""
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Event:
    """Something that happened: ``kind`` is "detection" (a true positive), "false_positive" or "acquisition"."""

    t: float
    kind: str
    uav: int


class Particles(NamedTuple):
    """Every UAV's particles, ``(U, N)`` each: edge index, metres along the edge, speed m/s, weight."""

    edge: np.ndarray
    s: np.ndarray
    v: np.ndarray
    w: np.ndarray


class State:
    """Read-only views of a :class:`~cosim.engine.simulation.Simulation` (``sim.state``).

    Arrays are views of the engine's own (``writeable=False``): valid until the next ``step``; copy what
    you keep.
    """

    def __init__(self, sim: "Simulation"):
        self._sim = sim

    @property
    def status(self) -> str | None:
        return self._sim.status

    @property
    def tick(self) -> int:
        return getattr(self._sim, "tick", 0)

    @property
    def t(self) -> float:
        """Simulated time, s."""
        return self.tick * self._sim.scenario.sim.dt

    @property
    def target(self) -> "TargetPose":
        """The target's pose: x, y (network metres), heading (rad), edge, s (m along it), speed (m/s)."""
        return self._sim.pose

    @property
    def target_edge(self) -> int:
        return int(self._sim.pose.edge)

    @property
    def uav_xyz(self) -> np.ndarray:
        """(U, 3) positions, network metres (z: altitude)."""
        return readonly(self._sim.team.xyz)

    @property
    def uav_yaw(self) -> np.ndarray:
        """(U,) headings, rad."""
        return readonly(self._sim.team.yaw)

    @property
    def paths(self) -> list[np.ndarray]:
        """Each UAV's current edge and the rest of its plan."""
        team = self._sim.team
        return [readonly(np.asarray(team.planned_edges(i), dtype=np.int64)) for i in range(team.U)]

    @property
    def pmf(self) -> np.ndarray | None:
        """(U, E) each UAV's edge pmf (eq. 6), or None when no filter runs."""
        p = self._sim.pmf
        return None if p is None else readonly(p)

    @property
    def particles(self) -> Particles | None:
        """Every UAV's particle arrays, or None when no filter runs."""
        b = self._sim.bank
        if b is None:
            return None
        return Particles(readonly(b.edge), readonly(b.s), readonly(b.v), readonly(b.w))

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
        return tuple(self._sim.events)
