"""Sub-edge bins: the cells a belief's pmf is over (``comms.bins_m``; the paper's §6: "finer partitions of
the edges would be possible").

With ``bins_m = 0`` (the default, as in the paper) the cells are the edges: bin ``b`` is edge ``b``, and every
pmf of the filters, the messages and the fusion rules is the edge pmf of eq. 6. With ``bins_m > 0`` edge ``e``
of length L_e is cut into n_e = ceil(L_e / bins_m) bins of equal length L_e / n_e (so no bin is longer than
``bins_m``, and an edge no longer than ``bins_m`` is one bin): bin ``ptr[e] + j`` covers
[j L_e / n_e, (j + 1) L_e / n_e) of edge e (the last one includes the edge's end). The filters' histograms
(eq. 6 over bins), the messages' pmfs, the fusion (eq. 13, 27) and eq. 28 (reweighting per bin, relocation
uniform within a bin) then work on the B bins; the planners and the observers read the edge pmf, each edge's
bins summed (:meth:`Bins.to_edges`). A ``bins_m`` at least the longest edge gives one bin per edge: through
the bins' lookups, the same trial, bit for bit, as ``bins_m = 0``.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.world.network import RoadNetwork


class Bins:
    """The cells of a network's beliefs (module docstring): ``n`` bins; per edge ``ptr`` int64 (E + 1, its first
    bin and one past its last), ``inv`` float64 (E, bins per metre: n_e / L_e, 0 for whole edges) and ``last``
    int64 (E, n_e − 1); per bin ``edge`` int32 (B), ``start`` and ``length`` float64 (B, metres along its
    edge)."""

    def __init__(self, net: RoadNetwork, bins_m: float = 0.0):
        if not (bins_m >= 0.0 and math.isfinite(bins_m)):
            raise ValueError(f"bins_m must be a finite length >= 0, got {bins_m!r}")
        self.bins_m = float(bins_m)
        length = np.ascontiguousarray(net.length, dtype=np.float64)
        E = length.shape[0]
        if bins_m > 0:
            per = np.maximum(np.ceil(length / bins_m - 1e-9), 1).astype(np.int64)
        else:
            per = np.ones(E, dtype=np.int64)
        self.ptr = np.zeros(E + 1, dtype=np.int64)
        np.cumsum(per, out=self.ptr[1:])
        self.n = int(self.ptr[-1])
        #: bins_m > 0: the kernels look each particle's bin up (with bins_m = 0 they take its edge as it is)
        self.on = bool(bins_m > 0)
        self.last = per - 1
        self.inv = per / np.where(length > 0, length, 1.0) if self.on else np.zeros(E)
        self.edge = np.repeat(np.arange(E, dtype=np.int32), per)
        j = np.arange(self.n, dtype=np.int64) - self.ptr[:-1][self.edge]
        step = length[self.edge] / per[self.edge]
        self.start = j * step if self.on else np.zeros(self.n)
        self.length = step if self.on else length.copy()
        self.n_edges = E

    def __repr__(self) -> str:
        return f"Bins({self.n} bins over {self.n_edges} edges, bins_m={self.bins_m:g})"

    @property
    def fields(self) -> tuple:
        """What the kernels read (:data:`~cosim.belief.particles.FILTER_FIELDS`' ``bin_*``)."""
        return self.on, self.ptr, self.inv, self.last, self.edge, self.start, self.length

    def of(self, edge: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The bin of each point ``s`` metres along ``edge`` (arrays of one shape)."""
        edge = np.asarray(edge)
        if not self.on:
            return edge.astype(np.int64)
        j = np.minimum((np.asarray(s, dtype=np.float64) * self.inv[edge]).astype(np.int64), self.last[edge])
        return self.ptr[edge] + np.maximum(j, 0)

    def to_edges(self, pmf: np.ndarray) -> np.ndarray:
        """The edge pmf of a bin pmf ``(..., B)``: each edge's bins summed, ``(..., E)``; the array itself when
        the bins are the edges."""
        if not self.on:
            return pmf
        return np.add.reduceat(np.asarray(pmf, dtype=np.float64), self.ptr[:-1], axis=-1)
