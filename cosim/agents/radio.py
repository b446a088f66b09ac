"""Radio: who hears whom, and the messages that carry beliefs between UAVs.

At every comms tick each UAV broadcasts one message — its edge pmf as float32 non-zero bins (edge
indices int32 + values float32) and its pose — to every UAV within the comm radius ``r_d``; each
delivery is lost independently with ``loss_prob``. All messages of a tick are built from a snapshot
taken before any fusion, so the order in which UAVs fuse does not matter across UAVs; each receiver
then fuses its own pmf with each received one in sender-id order (eq. 27) and reweights its
particles once with the result (eq. 28).

Accounting: ``messages_sent[i]`` counts deliveries attempted by sender i (one per receiver in
range, lost or not), ``bytes_sent[i]`` their payload: 8 bytes per non-zero bin plus a 32-byte
header (sender id, time, pose x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.world.buildings import crossing

HEADER_BYTES = 32

#: the obstacle model's defaults (``comms.*``): Veins' example configuration (veins/examples/veins: 20 mW =
#: 13 dBm at 5.89 GHz, free-space exponent 2, the decoder's floor at -110 dBm) and its
#: SimpleObstacleShadowing building type (9 dB per wall cut, 0.4 dB per metre inside; Sommer et al.,
#: "A computationally inexpensive empirical model of IEEE 802.11p radio shadowing in urban environments",
#: WONS 2011). ref_loss_db is the free-space loss at 1 m: 20 log10(4 pi f / c) at 5.89 GHz.
OBSTACLE_DEFAULTS = {"tx_power_dbm": 13.0, "ref_loss_db": 47.86, "path_loss_exponent": 2.0, "wall_loss_db": 9.0,
                     "metre_loss_db": 0.4, "rx_threshold_dbm": -110.0}


@dataclass
class Message:
    sender: int
    edges: np.ndarray  # int32
    mass: np.ndarray  # float32
    pose: np.ndarray  # (3,)

    @property
    def nbytes(self) -> int:
        return HEADER_BYTES + self.edges.nbytes + self.mass.nbytes

    def dense(self, n_edges: int) -> np.ndarray:
        """The pmf as a dense float64 vector (built once: every receiver shares the message)."""
        p = self.__dict__.get("_dense")
        if p is None or p.shape[0] != n_edges:
            p = np.zeros(n_edges)
            p[self.edges] = self.mass
            self.__dict__["_dense"] = p
        return p


def in_range(xy: np.ndarray, radius_m: float) -> np.ndarray:
    """Symmetric boolean matrix ``(U, U)``: pairs within ``radius_m`` (horizontal), diagonal False."""
    if radius_m <= 0:  # no radio: not even two UAVs at one point hear each other
        return np.zeros((len(xy), len(xy)), dtype=bool)
    return _in_range(np.ascontiguousarray(xy, dtype=np.float64), float(radius_m))


@numba.njit(cache=True)
def _in_range(xy, r):  # pragma: no cover
    U = xy.shape[0]
    m = np.zeros((U, U), dtype=np.bool_)
    for i in range(U):
        for j in range(i + 1, U):
            if math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]) <= r:  # C's hypot, as np.hypot
                m[i, j] = True
                m[j, i] = True
    return m


@numba.njit(cache=True)
def _account(reach, delivered, pmfs, counts, payload_bytes, header, sent, nbytes, received, lost):  # pragma: no cover
    """One comms tick's accounting (see :meth:`Radio.deliver`); ``payload_bytes`` < 0: 8 per non-zero bin."""
    U, E = pmfs.shape
    for j in range(U):
        fan = 0
        for i in range(U):
            if reach[j, i]:
                fan += 1
                if not delivered[j, i]:
                    lost[j] += 1
            if delivered[j, i]:
                received[i] += 1
        pb = payload_bytes[j]
        if pb < 0:
            pb = 0
            for e in range(E):
                if pmfs[j, e] > 0:
                    pb += 8
        sent[j] += fan * counts[j]
        nbytes[j] += fan * (header + pb)


@numba.njit(cache=True)
def _deliver_disk(xy, r, pmfs, counts, payload_bytes, header, acct, delivered, payload):  # pragma: no cover
    """:meth:`Radio.deliver` of the disk model without message loss, in one pass: the pairs within ``r``
    (:func:`in_range`'s test), the float32 payload, and the accounting of :func:`_account` when any pair is
    in range (``acct``: the counters sent, bytes, received, lost)."""
    U, E = pmfs.shape
    anyone = False
    if r > 0:
        for i in range(U):
            for j in range(i + 1, U):
                if math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]) <= r:
                    delivered[i, j] = True
                    delivered[j, i] = True
                    anyone = True
    for j in range(U):
        for e in range(E):
            payload[j, e] = np.float32(pmfs[j, e])
    if anyone:
        _account(delivered, delivered, pmfs, counts, payload_bytes, header, acct[0], acct[1], acct[2], acct[3])
    return anyone


@numba.njit(cache=True)
def _received_power(xyz, tx, ref, n, wall_db, metre_db, h, x0, y0, inv_cell):  # pragma: no cover
    """dBm received for every pair (symmetric): log-distance path loss plus the buildings' term."""
    U = xyz.shape[0]
    out = np.full((U, U), -np.inf)
    for i in range(U):
        for j in range(i + 1, U):
            d = math.sqrt((xyz[i, 0] - xyz[j, 0]) ** 2 + (xyz[i, 1] - xyz[j, 1]) ** 2 + (xyz[i, 2] - xyz[j, 2]) ** 2)
            walls, inside = crossing(xyz[i, 0], xyz[i, 1], xyz[i, 2], xyz[j, 0], xyz[j, 1], xyz[j, 2], h, x0, y0,
                                     inv_cell)
            p = tx - ref - 10.0 * n * math.log10(max(d, 1.0)) - wall_db * walls - metre_db * inside
            out[i, j] = p
            out[j, i] = p
    return out


class Radio:
    """The team's radio links (one generator for message loss).

    ``model = "disk"``: every pair within ``radius_m`` hears each other. ``"obstacle"`` (needs ``grid``, a
    :class:`cosim.world.buildings.HeightGrid`): within the radius (a hard cap), a pair hears each other when
    the received power — ``tx − ref − 10 n log10(d / 1 m) − wall·walls − metre·metres`` over the 3D line
    between them, buildings counted only where the line passes below their roofs — reaches ``threshold``.
    ``margin`` holds the last tick's received power minus the threshold (dB) per pair.
    """

    def __init__(self, n_uavs: int, radius_m: float, loss_prob: float, rng: np.random.Generator, *,
                 model: str = "disk", grid=None, params: dict | None = None):
        self.U = int(n_uavs)
        self.radius_m = float(radius_m)
        self.loss_prob = float(loss_prob)
        self.rng = rng
        self.model = model
        if model not in ("disk", "obstacle"):
            raise ValueError(f"unknown radio model {model!r}")
        if model == "obstacle" and grid is None:
            raise ValueError("the obstacle radio needs the buildings' height grid")
        self.grid = grid
        self.params = {**OBSTACLE_DEFAULTS, **(params or {})}
        self.messages_sent = np.zeros(self.U, dtype=np.int64)
        self.bytes_sent = np.zeros(self.U, dtype=np.int64)
        self.received = np.zeros(self.U, dtype=np.int64)
        self.messages_lost = np.zeros(self.U, dtype=np.int64)  #: per sender: deliveries lost (obstacles, loss)
        self.margin: np.ndarray | None = None
        self._defaults: dict[int, np.ndarray] = {}  # per-sender default arrays of deliver (read by the kernels)

    def reach(self, xyz: np.ndarray) -> np.ndarray:
        """Who can hear whom now: the disk, and with the obstacle model the received power (bool (U, U))."""
        r = in_range(xyz[:, :2], self.radius_m)
        if self.model == "obstacle" and r.any():
            p = self.params
            power = _received_power(np.ascontiguousarray(xyz, dtype=np.float64), p["tx_power_dbm"], p["ref_loss_db"],
                                    p["path_loss_exponent"], p["wall_loss_db"], p["metre_loss_db"], *self.grid.args())
            self.margin = power - p["rx_threshold_dbm"]
            return r & (self.margin >= 0.0)
        return r

    def links(self, xy: np.ndarray) -> list[tuple[int, int]]:
        """Linked pairs (i < j): within the radius; with the obstacle model ``xy`` must be ``(U, 3)`` and the
        received power must reach the threshold too."""
        m = self.reach(xy) if self.model == "obstacle" and xy.shape[1] == 3 else in_range(xy[:, :2], self.radius_m)
        i, j = np.nonzero(np.triu(m, 1))
        return list(zip(i.tolist(), j.tolist()))

    def deliver(self, xyz: np.ndarray, pmfs: np.ndarray, counts: np.ndarray | None = None,
                payload_bytes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One comms tick: every UAV broadcasts its pmf snapshot; returns ``(delivered, payload)``.

        ``delivered[j, i]`` is True when UAV i received UAV j's message; ``payload`` ``(U, E)``
        float32 is what the messages carry (each sender's pmf rounded to float32; a message holds its
        sender's non-zero bins). Updates the accounting: per receiver in range, sender j is charged
        ``counts[j]`` messages (default 1) and ``HEADER_BYTES + payload_bytes[j]`` bytes (default: 8 per
        non-zero pmf bin), whatever the fusion rule puts in them. The same as :meth:`links_now` then
        :meth:`account`.
        """
        if self.model == "disk" and self.loss_prob <= 0:  # the common case in one compiled pass
            pmfs = np.ascontiguousarray(pmfs, dtype=np.float64)
            delivered = np.zeros((self.U, self.U), dtype=np.bool_)
            payload = np.empty(pmfs.shape, dtype=np.float32)
            _deliver_disk(np.ascontiguousarray(xyz[:, :2], dtype=np.float64), self.radius_m, pmfs,
                          self._per_sender(1 if counts is None else counts),
                          self._per_sender(-1 if payload_bytes is None else payload_bytes), HEADER_BYTES,
                          (self.messages_sent, self.bytes_sent, self.received, self.messages_lost), delivered, payload)
            return delivered, payload
        reach, delivered = self.links_now(xyz)
        return delivered, self.account(reach, delivered, pmfs, counts, payload_bytes)

    def links_now(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Who tries to reach whom at this tick and who gets through: ``(attempted, delivered)``, bool (U, U).
        Attempted: every pair within the radius; delivered: those the obstacle model lets through and the
        loss draw keeps (the loss draws come from the radio's own generator, here)."""
        disk = in_range(xyz[:, :2], self.radius_m)
        if not disk.any():
            return disk, disk
        delivered = disk & self.reach(xyz) if self.model == "obstacle" else disk
        if self.loss_prob > 0:
            delivered = delivered & ~(self.rng.random((self.U, self.U)) < self.loss_prob)
        return disk, delivered

    def account(self, attempted: np.ndarray, delivered: np.ndarray, pmfs: np.ndarray, counts: np.ndarray | None = None,
                payload_bytes: np.ndarray | None = None) -> np.ndarray:
        """Charge a tick's messages (see :meth:`deliver`) for the pairs :meth:`links_now` gave; returns the
        float32 payload."""
        payload = pmfs.astype(np.float32)
        if attempted.any():
            _account(np.ascontiguousarray(attempted), np.ascontiguousarray(delivered), np.ascontiguousarray(pmfs),
                     self._per_sender(1 if counts is None else counts),
                     self._per_sender(-1 if payload_bytes is None else payload_bytes),  # -1: 8 per non-zero bin
                     HEADER_BYTES, self.messages_sent, self.bytes_sent, self.received, self.messages_lost)
        return payload

    def _per_sender(self, x) -> np.ndarray:
        if isinstance(x, int):  # the defaults: one message each, or 8 bytes per non-zero bin (-1)
            out = self._defaults.get(x)
            if out is None:
                out = self._defaults[x] = np.full(self.U, x, dtype=np.int64)
            return out
        out = np.empty(self.U, dtype=np.int64)  # a fresh C array: one kernel signature whatever the caller passed
        out[:] = x
        return out

    def exchange(self, xyz: np.ndarray, pmfs: np.ndarray) -> list[list[Message]]:
        """:meth:`deliver` as messages: per receiver, the messages it got, in sender order."""
        delivered, payload = self.deliver(xyz, pmfs)
        inbox: list[list[Message]] = [[] for _ in range(self.U)]
        for j in np.flatnonzero(delivered.any(axis=1)):
            nz = np.flatnonzero(pmfs[j] > 0).astype(np.int32)
            msg = Message(int(j), nz, payload[j, nz], xyz[j].copy())
            for i in np.flatnonzero(delivered[j]):
                inbox[i].append(msg)
        return inbox


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the radio's kernels on a two-UAV tick."""
    radio = Radio(2, 10.0, 0.0, np.random.default_rng(0))
    radio.deliver(np.zeros((2, 3)), np.full((2, 2), 0.5))
    Radio(2, 10.0, 0.1, np.random.default_rng(0)).deliver(np.zeros((2, 3)), np.full((2, 2), 0.5))
