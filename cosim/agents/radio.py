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

from dataclasses import dataclass

import numpy as np

HEADER_BYTES = 32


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
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    m = d <= radius_m
    np.fill_diagonal(m, False)
    return m


class Radio:
    """The team's radio links (one generator for message loss)."""

    def __init__(self, n_uavs: int, radius_m: float, loss_prob: float, rng: np.random.Generator):
        self.U = int(n_uavs)
        self.radius_m = float(radius_m)
        self.loss_prob = float(loss_prob)
        self.rng = rng
        self.messages_sent = np.zeros(self.U, dtype=np.int64)
        self.bytes_sent = np.zeros(self.U, dtype=np.int64)
        self.received = np.zeros(self.U, dtype=np.int64)

    def links(self, xy: np.ndarray) -> list[tuple[int, int]]:
        m = in_range(xy, self.radius_m)
        i, j = np.nonzero(np.triu(m, 1))
        return list(zip(i.tolist(), j.tolist()))

    def deliver(self, xyz: np.ndarray, pmfs: np.ndarray, counts: np.ndarray | None = None,
                payload_bytes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One comms tick: every UAV broadcasts its pmf snapshot; returns ``(delivered, payload)``.

        ``delivered[j, i]`` is True when UAV i received UAV j's message; ``payload`` ``(U, E)``
        float32 is what the messages carry (each sender's pmf rounded to float32; a message holds its
        sender's non-zero bins). Updates the accounting: per receiver in range, sender j is charged
        ``counts[j]`` messages (default 1) and ``HEADER_BYTES + payload_bytes[j]`` bytes (default: 8 per
        non-zero pmf bin), whatever the fusion rule puts in them.
        """
        reach = in_range(xyz[:, :2], self.radius_m)
        payload = pmfs.astype(np.float32)
        if not reach.any():
            return reach, payload
        delivered = reach
        if self.loss_prob > 0:
            delivered = reach & ~(self.rng.random((self.U, self.U)) < self.loss_prob)
        fan_out = reach.sum(axis=1)
        if payload_bytes is None:
            payload_bytes = 8 * np.count_nonzero(pmfs > 0, axis=1)
        self.messages_sent += fan_out if counts is None else fan_out * counts
        self.bytes_sent += fan_out * (HEADER_BYTES + payload_bytes)
        self.received += delivered.sum(axis=0)
        return delivered, payload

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
