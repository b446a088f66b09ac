"""Resampling of the filters (§2.1, eq. 4): systematic resampling of a row, and the rows' Σ w² (N_eff)."""

from __future__ import annotations

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source

@numba.njit(cache=True)
def systematic_row(i, u0, F, idx, e2, s2, v2):  # pragma: no cover
    """Systematic resampling of row i in place: particle k copies the first j whose cumulative weight
    reaches (u0 + k) / N (a merge walk, equal to searchsorted on the cumsum)."""
    w, edge, s, v = F.w, F.edge, F.s, F.v
    N = w.shape[1]
    j = 0
    c = w[i, 0]
    for k in range(N):
        target = (u0 + k) / N
        while c < target and j < N - 1:
            j += 1
            c += w[i, j]
        idx[k] = j
    for k in range(N):
        e2[k] = edge[i, idx[k]]
        s2[k] = s[i, idx[k]]
        v2[k] = v[i, idx[k]]
    for k in range(N):
        edge[i, k] = e2[k]
        s[i, k] = s2[k]
        v[i, k] = v2[k]
        w[i, k] = 1.0 / N
    if F.nh_next.shape[0] > 0:  # the destinations go with their particles (e2 as scratch: both int32)
        dest = F.dest
        for k in range(N):
            e2[k] = dest[i, idx[k]]
        for k in range(N):
            dest[i, k] = e2[k]
    lacc = F.lacc
    for j in range(lacc.shape[1]):  # the channel rule's log factors go with their particles (s2 as scratch)
        for k in range(N):
            s2[k] = lacc[i, j, idx[k]]
        for k in range(N):
            lacc[i, j, k] = s2[k]
    if F.wait.shape[1] > 0:  # the street speeds' waits go with their particles (s2 as scratch)
        wait = F.wait
        for k in range(N):
            s2[k] = wait[i, idx[k]]
        for k in range(N):
            wait[i, k] = s2[k]


@numba.njit(cache=True)
def systematic(rows, u0, F):  # pragma: no cover
    """Systematic resampling of the given rows in place (weights reset to 1/N)."""
    N = F.w.shape[1]
    idx = np.empty(N, dtype=np.int64)
    e2 = np.empty(N, dtype=F.edge.dtype)
    s2 = np.empty(N)
    v2 = np.empty(N)
    for r in range(rows.shape[0]):
        systematic_row(rows[r], u0[r], F, idx, e2, s2, v2)


@numba.njit(cache=True)
def sum_sq(w):  # pragma: no cover
    out = np.zeros(w.shape[0])
    for i in range(w.shape[0]):
        acc = 0.0
        for k in range(w.shape[1]):
            acc += w[i, k] * w[i, k]
        out[i] = acc
    return out
