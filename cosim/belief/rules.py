"""Fusion rules: what a UAV does with the messages its team mates' radios delivered (paper §3.2).

A rule is a :class:`FusionRule`; the engine calls :meth:`FusionRule.fuse` once per comms tick in which
anything was delivered, with every receiver at once (batched), and the rule updates the receivers'
beliefs in place: the particle bank's rows and their edge pmfs. Rules are registered by name in
:data:`FUSION_RULES`; a scenario picks one with ``comms.fusion`` (a registered name or
``"module:attr"``).

Built-ins (each with its equation in docs/method.md):

``hellinger`` (default; alias ``sequential``)
    Eq. 13 / 27 folded over the received pmfs in sender-id order, then eq. 28 once per receiver.
``hellinger_joint`` (alias ``joint``)
    One n-way barycentre r ∝ (Σ_j √p_j)² of the receiver's own pmf and all received ones, then eq. 28.
``geometric``
    The log-linear pool (normalised geometric mean, Chernoff fusion with equal weights)
    r ∝ Π_j p̃_j^{1/n} over the receiver's own and the n − 1 received pmfs, each first floored by mixing
    in ``comms.geometric_floor`` of the uniform-by-length pmf; then eq. 28.
``measurements``
    No pmfs: each UAV broadcasts its own camera frames (time, footprint, z) and relays the ones it
    received, up to ``comms.relay_hops`` times; a receiver applies every frame it has not applied yet
    to its own filter (eq. 3 with eq. 30–33).
``centralized``
    A reference, not a radio: one team filter fed by every UAV's camera frame, whose pmf every UAV
    takes (eq. 28) at every comms tick, whatever the radio delivers.
``channel``
    The channel filter of the paper's eq. 5, computed (:mod:`cosim.belief.channel`): the receiver's pmf times each
    heard team mate's news, its belief divided by what the two already shared (from the sender's particles); then eq. 28.
``none``
    No belief exchange; the radio still carries poses (κ and the avoidance altitudes use them).

A message carries what :class:`Messages` holds: every sender's pmf snapshot (float32, taken before any
fusion), its pose, and the camera frames (detections and footprints) of the team since the previous
comms tick, so a rule may fuse beliefs, replay team mates' observations, or do nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.agents.camera import CameraFrame
from cosim.belief.fusion import SHARED_SUMS_MIN_UAVS, fuse_inboxes
from cosim.belief.bank import ParticleBank
from cosim.belief.frames import CHANNEL, FOLD, JOINT
from cosim.common.registry import Registry


@dataclass(frozen=True)
class Messages:
    """What the radio delivered at one comms tick (read-only arrays; senders and receivers by UAV id)."""

    t: float  #: simulated time, s
    delivered: np.ndarray  #: bool (U, U): ``delivered[j, i]`` — receiver i got sender j's message
    pmf: np.ndarray  #: float32 (U, B): each sender's pmf over the cells (edges, or comms.bins_m bins), before fusion
    pose: np.ndarray  #: (U, 3): each sender's position x, y, z at the tick
    frames: tuple[CameraFrame, ...] = field(default=())  #: the team's camera frames since the last comms tick

    @property
    def receivers(self) -> np.ndarray:
        """bool (U,): the UAVs that got at least one message."""
        return self.delivered.any(axis=0)

    def senders_of(self, i: int) -> np.ndarray:
        """The ids of the UAVs whose message receiver ``i`` got, in increasing order."""
        return np.flatnonzero(self.delivered[:, i])


@dataclass(frozen=True)
class FusionContext:
    """What a fusion rule is set up with, once per trial (:meth:`FusionRule.setup`)."""

    net: Any  #: the RoadNetwork
    n_uavs: int
    rng: np.random.Generator  #: the rule's own random stream (from the agent seed)
    bank: ParticleBank  #: every UAV's filter (rows by UAV id)
    frame_period_s: float  #: time between camera frames
    scenario: Any = None  #: the whole (validated) Scenario; a rule should not need it
    settings: Any = None  #: the rule's own settings (an instance of its ``Settings``), or None


#: payload of one camera frame in a message: sender id and frame index (int32 each), time (float64),
#: footprint centre, yaw and half sizes (float32 x 5), z (1 byte), padded to 8
FRAME_BYTES = 40


class FusionRule:
    """Base class of fusion rules.

    Subclasses override :meth:`fuse`. A rule object lives for one trial: the engine builds it with
    ``rule_class(scenario)`` and calls :meth:`setup` once the filters exist; it may keep state across
    comms ticks.
    """

    #: the rule's own ``[comms]`` keys, a dataclass validated at load (:mod:`cosim.common.settings`), or None
    Settings: type | None = None
    #: the rule reads ``Messages.frames`` (the engine then keeps the team's frames of each comms period)
    uses_frames: bool = False
    #: False: :meth:`fuse` is called at every comms tick, also when the radio delivered nothing
    needs_delivery: bool = True

    def __init__(self, scenario=None):
        self.scenario = scenario
        self.ctx: FusionContext | None = None

    def setup(self, ctx: FusionContext) -> None:
        """Called once per trial, after the filters are built and before the first comms tick."""
        self.ctx = ctx

    def kernel(self, n_uavs: int) -> int | None:
        """The compiled comms tick this rule's :meth:`fuse` equals for a team of ``n_uavs``, if any:
        :data:`~cosim.belief.particles.FOLD` (``bank.fuse_inboxes(pmf, msgs.pmf, msgs.delivered)``) or
        :data:`~cosim.belief.particles.JOINT` (the same with ``joint=True``), with the default
        :meth:`outgoing`. The belief worker may then run the tick on its thread instead of calling
        :meth:`fuse`. None (the default): :meth:`fuse` always runs. A subclass that overrides :meth:`fuse` must
        override this too."""
        return None

    def outgoing(self, pmf: np.ndarray, frames: tuple) -> tuple[np.ndarray | None, np.ndarray | None]:
        """What each UAV sends at this comms tick, for the radio's accounting: ``(messages, payload bytes)``
        per delivery, arrays (U,); ``(None, None)``: one message with the pmf's non-zero bins (8 bytes each)."""
        return None, None

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        """Update the receivers' beliefs in place; return bool (U,): which beliefs changed.

        ``bank`` holds every UAV's particles (rows by UAV id); ``pmf (U, B)`` their pmfs over the belief's cells
        (``bank.bins``: the edges, or with ``comms.bins_m`` sub-edge bins), which the rule must keep equal to the
        rows' histograms (``bank.apply_pmfs`` does both; ``bank.edge_pmf`` sums bins per edge).
        """
        raise NotImplementedError


class Hellinger(FusionRule):
    """Eq. 13 / 27 folded per message in sender-id order, then eq. 28 (the paper's rule)."""

    joint = False

    def kernel(self, n_uavs: int) -> int | None:
        if self.joint:  # large teams share one sum per inbox, in Python (see fuse)
            return JOINT if n_uavs < SHARED_SUMS_MIN_UAVS else None
        return FOLD

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        if self.joint and bank.U >= SHARED_SUMS_MIN_UAVS:  # large teams: one shared sum per inbox
            fused, got = fuse_inboxes(pmf, msgs.pmf, msgs.delivered, joint=True)
            bank.apply_pmfs(fused, got, pmf)  # eq. 28 for every receiver; pmf rows become the new histograms
            return got
        # the same two steps in one compiled pass, each receiver's row on its own (in parallel threads)
        return bank.fuse_inboxes(pmf, msgs.pmf, msgs.delivered, joint=self.joint)


class HellingerJoint(Hellinger):
    """One n-way barycentre of the receiver's pmf and all received pmfs, then eq. 28."""

    joint = True


class Channel(FusionRule):
    """The channel filter (:mod:`cosim.belief.channel`): each receiver multiplies its belief by every heard team
    mate's news (the mate's belief divided by what the two already share, computed from the mate's particles),
    then eq. 28. Beliefs, not camera frames: it keeps a team mate's history across broken links, and
    divides out what came back from the receiver itself."""

    #: the bank keeps each particle's log factors per team mate (ParticleBank(channels=True))
    channels = True

    @dataclass(frozen=True)
    class Settings:
        """``[comms]`` keys of the channel filter."""

        channel_floor: float = 1e-3  #: each pmf mixed with this much of the uniform-by-length pmf before dividing

        def problems(self):
            if not 0.0 < self.channel_floor < 1.0:
                yield "channel_floor", f"must be in (0, 1), got {self.channel_floor:g}"

    def kernel(self, n_uavs: int) -> int | None:
        return CHANNEL

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        return bank.fuse_inboxes(pmf, msgs.pmf, msgs.delivered, mode=CHANNEL)


class NoFusion(FusionRule):
    """No belief exchange: messages carry only poses (the header), beliefs are left alone."""

    def outgoing(self, pmf, frames):
        U = len(pmf)
        return np.ones(U, dtype=np.int64), np.zeros(U, dtype=np.int64)

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        return np.zeros(len(pmf), dtype=bool)


def geometric_pool(own: np.ndarray, received: np.ndarray, delivered: np.ndarray, floor: float,
                   prior: np.ndarray) -> np.ndarray:
    """The log-linear pool of every receiver (rows of ``own``) with the pmfs it received.

    r_i ∝ exp( (log p̃_i + Σ_{j → i} log p̃_j) / n_i ),  p̃ = (1 − floor) p + floor · prior,
    n_i = 1 + (number of messages i got); rows that got nothing are returned as they are (``own``).
    ``received`` (U, E) holds the senders' pmfs, ``delivered[j, i]`` who got whose.
    """
    own = np.asarray(own, dtype=np.float64)
    got = delivered.any(axis=0)
    out = own.copy()
    if not got.any():
        return out
    senders = delivered.any(axis=1)
    lo = np.log((1.0 - floor) * own + floor * prior)
    lr = np.zeros_like(lo)
    lr[senders] = np.log((1.0 - floor) * np.asarray(received, dtype=np.float64)[senders] + floor * prior)
    n = 1.0 + delivered.sum(axis=0)
    if len(own) < SHARED_SUMS_MIN_UAVS:  # small teams: the matrix product is cheaper than grouping
        acc = lo + delivered.T.astype(np.float64) @ lr
        a = acc[got] / n[got, None]
        a -= a.max(axis=1, keepdims=True)
        r = np.exp(a)
        out[got] = r / r.sum(axis=1, keepdims=True)
        return out
    # receivers with the same closed inbox (senders heard, plus themselves; the whole team at full comms)
    # share one sum of log-pmfs: O(U E) instead of a (U, U) x (U, E) product
    closed = delivered.copy()
    np.fill_diagonal(closed, True)
    acc = np.empty_like(lo)
    groups: dict[bytes, list[int]] = {}
    for i in np.flatnonzero(got):
        groups.setdefault(closed[:, i].tobytes(), []).append(int(i))
    for members in groups.values():
        m = np.asarray(members)
        acc[m] = lr[closed[:, m[0]]].sum(axis=0)[None, :] - lr[m] + lo[m]
    a = acc[got] / n[got, None]
    a -= a.max(axis=1, keepdims=True)
    r = np.exp(a)
    out[got] = r / r.sum(axis=1, keepdims=True)
    return out


class Geometric(FusionRule):
    """The log-linear pool of the receiver's and the received pmfs (equal weights), then eq. 28."""

    @dataclass(frozen=True)
    class Settings:
        """``[comms]`` keys of the geometric pool."""

        geometric_floor: float = 1e-3  #: each pmf mixed with this much of the uniform-by-length prior

        def problems(self):
            if not 0.0 < self.geometric_floor < 1.0:
                yield "geometric_floor", f"must be in (0, 1), got {self.geometric_floor:g}"

    def setup(self, ctx: FusionContext) -> None:
        super().setup(ctx)
        length = np.asarray(ctx.bank.bins.length, dtype=np.float64)  # (the cells: edges, or sub-edge bins)
        self.prior = length / length.sum()
        self.floor = float((ctx.settings or self.Settings()).geometric_floor)

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        fused = geometric_pool(pmf, msgs.pmf, msgs.delivered, self.floor, self.prior)
        got = msgs.receivers
        bank.apply_pmfs(fused, got, pmf)
        return got


def _frame_items(keys) -> tuple:
    """Arrays for :meth:`ParticleBank.observe_items` from ``[(frame, uav), ...]``."""
    f = [fr for fr, _ in keys]
    j = np.array([u for _, u in keys], dtype=np.int64)
    pick = lambda name: np.array([getattr(fr, name)[u] for fr, u in zip(f, j)], dtype=np.float64)  # noqa: E731
    xy = np.array([fr.xy[u] for fr, u in zip(f, j)], dtype=np.float64).reshape(-1, 2)
    alt = None if any(fr.alt is None for fr in f) else pick("alt")
    return (pick("lk_in"), pick("lk_out")), xy, pick("yaw"), pick("half_along"), pick("half_across"), alt


def apply_frames(bank: ParticleBank, rows, items) -> np.ndarray:
    """Apply camera observations to filter rows: ``rows[k]`` gets ``items[k]`` = (CameraFrame, uav).

    The one place both frame-exchanging rules (``measurements``, ``centralized``) update beliefs, so
    they apply the same likelihood (eq. 3 with eq. 30–33) in the same way. Returns the rows touched."""
    if not len(items):
        return np.zeros(0, dtype=np.int64)
    lk, xy, yaw, ha, hc, alt = _frame_items(items)
    return bank.observe_items(np.asarray(rows, dtype=np.int64), lk, xy, yaw, ha, hc, alt)


class Centralized(FusionRule):
    """One team filter fed by every UAV's camera frame, whatever the radio delivers; every UAV takes its pmf.

    A reference for what full sharing gives (not a bound: UAVs planning on one shared belief may herd).
    The team filter has the UAVs' own filter settings and its own random stream; at every comms tick it
    predicts to each new frame's time and applies the whole team's observations of that frame, resamples
    when due, and every UAV's filter is reweighted to its pmf (eq. 28).
    """

    uses_frames = True
    needs_delivery = False

    def setup(self, ctx: FusionContext) -> None:
        super().setup(ctx)
        b = ctx.bank
        self.team = ParticleBank(ctx.net, 1, b.N, max_speed_mps=b.vmax, speed_noise_mps=b.sigma,
                                 refresh_prob=b.refresh_prob, resample_threshold=b.resample_threshold, rng=ctx.rng,
                                 bins=b.bins, turn_cum=b.turn_cum, next_hop=b.next_hop, street=b.street)
        self.team.set_sight(*b.sight)  # camera occlusion: the team filter sees what the UAVs' filters see
        self.t = 0.0

    def outgoing(self, pmf, frames):
        U = len(pmf)
        return np.ones(U, dtype=np.int64), np.zeros(U, dtype=np.int64)  # the radio carries poses only

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        U = len(pmf)
        for fr in msgs.frames:
            self.team.predict(fr.t - self.t)
            self.t = fr.t
            apply_frames(self.team, np.zeros(U, dtype=np.int64), [(fr, j) for j in range(U)])
            self.team.resample_if_needed()
        team_pmf = self.team.histogram_one(0)
        rows = np.ones(U, dtype=bool)
        bank.apply_pmfs(np.broadcast_to(team_pmf, pmf.shape).copy(), rows, pmf)
        return np.ones(U, dtype=np.int64)  # one team update per UAV


class Measurements(FusionRule):
    """Camera frames instead of pmfs: own frames broadcast, received ones relayed up to ``relay_hops`` times.

    Each UAV keeps the frames it knows, by (UAV, frame index). At a comms tick it sends the frames it
    learnt since its last send (its own of this period, and received ones whose hop count allows one
    more relay); every receiver applies each frame it has not applied yet (never its own) to its own
    filter. A frame of the current camera period is exact (the particles are at that frame's time);
    an older one is applied to the current particles as if it were current (the target's motion since
    is ignored), and frames older than ``comms.frame_max_age_s`` are dropped.
    """

    uses_frames = True

    @dataclass(frozen=True)
    class Settings:
        """``[comms]`` keys of the frame exchange."""

        relay_hops: int = 2  #: how many times a camera frame is relayed onwards
        frame_max_age_s: float = 2.0  #: older frames received are dropped, not applied

        def problems(self):
            if self.relay_hops < 0:
                yield "relay_hops", f"must be >= 0, got {self.relay_hops}"
            if self.frame_max_age_s < 0:
                yield "frame_max_age_s", f"must be >= 0, got {self.frame_max_age_s:g}"

    def setup(self, ctx: FusionContext) -> None:
        super().setup(ctx)
        st = ctx.settings or self.Settings()
        self.hops = int(st.relay_hops)
        self.max_age = float(st.frame_max_age_s)
        U = ctx.n_uavs
        self.known: list[dict] = [dict() for _ in range(U)]  # per UAV: (uav, index) -> (frame, hops so far)
        self.outbox: list[list] = [[] for _ in range(U)]  # per UAV: keys to send at the next comms tick
        self.applied: list[set] = [set() for _ in range(U)]

    def _key(self, fr: CameraFrame, j: int) -> tuple[int, int]:
        return j, int(round(fr.t / self.ctx.frame_period_s))

    def outgoing(self, pmf, frames):
        U = len(pmf)
        for fr in frames:  # each UAV's own frames of this period go out first
            for j in range(U):
                key = self._key(fr, j)
                self.known[j][key] = (fr, 0)
                self.applied[j].add(key)  # its own filter applied it already
                self.outbox[j].append(key)
        n = np.array([len(b) for b in self.outbox], dtype=np.int64)
        return n, n * FRAME_BYTES

    def fuse(self, bank: ParticleBank, pmf: np.ndarray, msgs: Messages) -> np.ndarray:
        U = len(pmf)
        sent = [list(b) for b in self.outbox]
        self.outbox = [[] for _ in range(U)]
        rows, items = [], []
        applied = np.zeros(U, dtype=np.int64)
        for i in range(U):
            for j in msgs.senders_of(i):
                for key in sent[j]:
                    entry = self.known[j].get(key)
                    if entry is None or key in self.known[i] or key[0] == i:
                        continue
                    fr, h = entry
                    if msgs.t - fr.t > self.max_age + 1e-9:
                        continue
                    self.known[i][key] = (fr, h + 1)
                    if h + 1 <= self.hops:
                        self.outbox[i].append(key)  # relay it at the next comms tick
                    if key not in self.applied[i]:
                        self.applied[i].add(key)
                        rows.append(i)
                        items.append((fr, key[0]))
                        applied[i] += 1
        horizon = msgs.t - self.max_age - 1e-9  # forget what is too old to matter: the stores stay small
        for i in range(U):
            self.known[i] = {k: v for k, v in self.known[i].items() if v[0].t >= horizon}
            self.applied[i] = {k for k in self.applied[i] if k[1] * self.ctx.frame_period_s >= horizon}
        if rows:
            touched = apply_frames(bank, rows, items)
            for i in touched:
                pmf[i] = bank.histogram_one(int(i))
        return applied


def _check_rule(obj) -> None:
    if not (isinstance(obj, type) and issubclass(obj, FusionRule)) and not callable(obj):
        raise TypeError("expected a FusionRule subclass (or a callable returning a FusionRule)")


#: fusion rules by name (``comms.fusion``)
FUSION_RULES: Registry[type[FusionRule]] = Registry("fusion rule", "comms.fusion", _check_rule)
FUSION_RULES.register("hellinger", Hellinger, aliases=("sequential",))
FUSION_RULES.register("hellinger_joint", HellingerJoint, aliases=("joint",))
FUSION_RULES.register("geometric", Geometric)
FUSION_RULES.register("channel", Channel)
FUSION_RULES.register("measurements", Measurements)
FUSION_RULES.register("centralized", Centralized)
FUSION_RULES.register("none", NoFusion)


def make_fusion_rule(spec: str, scenario=None, *, base_dir: str | None = None, file: str | None = None) -> FusionRule:
    """The rule ``spec`` names (registered name, alias or ``"module:attr"``), built for ``scenario``."""
    rule = FUSION_RULES.resolve(spec, base_dir=base_dir, file=file)(scenario)
    if not isinstance(rule, FusionRule):
        from cosim.common.errors import UserError

        raise UserError(f"{spec!r} built a {type(rule).__name__}, not a FusionRule", file=file, key="comms.fusion")
    return rule
