"""Fusion rules: what a UAV does with the messages its team mates' radios delivered (paper §3.2).

A rule is a :class:`FusionRule`; the engine calls :meth:`FusionRule.fuse` once per comms tick in which
anything was delivered, with every receiver at once (batched), and the rule updates the receivers'
beliefs in place: the particle bank's rows and their edge pmfs. Rules are registered by name in
:data:`FUSION_RULES`; a scenario picks one with ``comms.fusion`` (a registered name or
``"module:attr"``).

Built-ins:

``hellinger`` (default; alias ``sequential``)
    Eq. 13 / 27 folded over the received pmfs in sender-id order, then eq. 28 once per receiver.
``hellinger_joint`` (alias ``joint``)
    One n-way barycentre r ∝ (Σ_j √p_j)² of the receiver's own pmf and all received ones, then eq. 28.
``none``
    Ignores every message (the radio still runs and counts its traffic): the "no cooperation" reference.

A message carries what :class:`Messages` holds: every sender's pmf snapshot (float32, taken before any
fusion), its pose, and the camera frames (detections and footprints) of the team since the previous
comms tick, so a rule may fuse beliefs, replay team mates' observations, or do nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cosim.belief.fusion import fuse_inboxes
from cosim.belief.particles import ParticleBank
from cosim.common.registry import Registry


@dataclass(frozen=True)
class CameraFrame:
    """One camera frame of the whole team: detections and footprints (read-only arrays)."""

    t: float  #: simulated time, s
    z: np.ndarray  #: int8 (U,) detections
    xy: np.ndarray  #: (U, 2) footprint centres, network metres
    yaw: np.ndarray  #: (U,) footprint orientation (heading), rad
    half_along: np.ndarray  #: (U,) half size along the heading, m
    half_across: np.ndarray  #: (U,) half size across the heading, m
    lk_in: np.ndarray  #: (U,) p(z | target inside the footprint) (:func:`cosim.agents.camera.likelihood_factors`)
    lk_out: np.ndarray  #: (U,) p(z | target outside)


@dataclass(frozen=True)
class Messages:
    """What the radio delivered at one comms tick (read-only arrays; senders and receivers by UAV id)."""

    t: float  #: simulated time, s
    delivered: np.ndarray  #: bool (U, U): ``delivered[j, i]`` — receiver i got sender j's message
    pmf: np.ndarray  #: float32 (U, E): each sender's edge pmf, snapshot before any fusion
    pose: np.ndarray  #: (U, 3): each sender's position x, y, z at the tick
    frames: tuple[CameraFrame, ...] = field(default=())  #: the team's camera frames since the last comms tick

    @property
    def receivers(self) -> np.ndarray:
        """bool (U,): the UAVs that got at least one message."""
        return self.delivered.any(axis=0)

    def senders_of(self, i: int) -> np.ndarray:
        """The ids of the UAVs whose message receiver ``i`` got, in increasing order."""
        return np.flatnonzero(self.delivered[:, i])


class FusionRule:
    """Base class of fusion rules.

    Subclasses override :meth:`fuse`. A rule object lives for one trial (the engine builds one per trial
    with ``rule_class(scenario)``); it may keep state across comms ticks.
    """

    #: the rule reads ``Messages.frames`` (the engine then keeps the frames of each comms period)
    uses_frames: bool = False

    def __init__(self, scenario=None):
        self.scenario = scenario

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        """Update the receivers' beliefs in place; return bool (U,): which beliefs changed.

        ``bank`` holds every UAV's particles (rows by UAV id); ``pmf (U, E)`` their edge pmfs, which the
        rule must keep equal to the rows' edge histograms (``bank.apply_pmfs`` does both).
        """
        raise NotImplementedError


class Hellinger(FusionRule):
    """Eq. 13 / 27 folded per message in sender-id order, then eq. 28 (the paper's rule)."""

    joint = False

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        fused, got = fuse_inboxes(pmf, msgs.pmf, msgs.delivered, joint=self.joint)
        bank.apply_pmfs(fused, got, pmf)  # eq. 28 for every receiver; pmf rows become the new histograms
        return got


class HellingerJoint(Hellinger):
    """One n-way barycentre of the receiver's pmf and all received pmfs, then eq. 28."""

    joint = True


class NoFusion(FusionRule):
    """Messages are delivered and counted, beliefs are left alone."""

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        return np.zeros(len(pmf), dtype=bool)


def _check_rule(obj) -> None:
    if not (isinstance(obj, type) and issubclass(obj, FusionRule)) and not callable(obj):
        raise TypeError("expected a FusionRule subclass (or a callable returning a FusionRule)")


#: fusion rules by name (``comms.fusion``)
FUSION_RULES: Registry[type[FusionRule]] = Registry("fusion rule", "comms.fusion", _check_rule)
FUSION_RULES.register("hellinger", Hellinger, aliases=("sequential",))
FUSION_RULES.register("hellinger_joint", HellingerJoint, aliases=("joint",))
FUSION_RULES.register("none", NoFusion)


def make_fusion_rule(spec: str, scenario=None, *, base_dir: str | None = None, file: str | None = None) -> FusionRule:
    """The rule ``spec`` names (registered name, alias or ``"module:attr"``), built for ``scenario``."""
    rule = FUSION_RULES.resolve(spec, base_dir=base_dir, file=file)(scenario)
    if not isinstance(rule, FusionRule):
        from cosim.common.errors import UserError

        raise UserError(f"{spec!r} built a {type(rule).__name__}, not a FusionRule", file=file, key="comms.fusion")
    return rule
