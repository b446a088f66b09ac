"""Eq. 28 and the relocation it needs: a row's particles scaled so each pmf cell sums to the fused pmf's mass, and the
lowest-weight particles moved to cells where the fused pmf puts mass the row has no particle on (docs/method.md)."""

from __future__ import annotations

import math

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.motion import draw_dest
from cosim.belief.structs import bin_of, row_sums

@numba.njit(cache=True)
def scale_to_pmf(i, F, fused, hist, own, cell):  # pragma: no cover
    """Scale row i's weights so each cell's particles sum to ``fused[b]`` (cells with no particle get
    nothing), renormalise, and write the row's histogram (over the cells: :func:`bin_of`) into ``hist``. False
    if nothing is left.

    ``own`` is the row's current histogram, or empty to count it here; ``cell`` its particles' cells
    (:func:`row_cells`)."""
    w = F.w
    N = w.shape[1]
    E = fused.shape[0]
    row_sums(F, i, cell, own, hist[:E])
    for e in range(E):
        hist[e] = fused[e] / hist[e] if hist[e] > 0 else 0.0  # the ratio, per cell
    tot = 0.0
    for k in range(N):
        ww = w[i, k] * hist[cell[k]]
        w[i, k] = ww
        tot += ww
    if not (tot > 0.0 and np.isfinite(tot)):
        return False
    for e in range(E):
        hist[e] = 0.0
    for k in range(N):
        ww = w[i, k] / tot
        w[i, k] = ww
        hist[cell[k]] += ww
    return True


@numba.njit(cache=True)
def quickselect(x, k):  # pragma: no cover
    """The k-th smallest value of ``x`` (0-based), ``np.partition(x, k)[k]``: Hoare's selection on a copy, the
    pivot the median of the range's first, middle and last values. Numba's ``np.partition`` computes the same
    value as fast, but its compilation took 7 s of the filters' 35 s cold compile (docs/benchmarks.md)."""
    a = x.copy()
    lo, hi = 0, a.shape[0] - 1
    while lo < hi:
        p, q, r = a[lo], a[(lo + hi) >> 1], a[hi]
        if p > q:
            p, q = q, p
        if q > r:  # q = median(p, q, r)
            q = r
            if p > q:
                q = p
        i, j = lo, hi
        while i <= j:  # a[lo:i] <= q, a[j + 1:hi + 1] >= q
            while a[i] < q:
                i += 1
            while a[j] > q:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:  # j < k < i: a[k] == q
            break
    return a[k]


@numba.njit(cache=True)
def kth_smallest(x, k):  # pragma: no cover
    """The k-th smallest value of ``x`` (0-based; ``np.partition(x, k)[k]``). For small k one pass with a
    bounded max-heap of the k + 1 smallest values seen (most values are rejected by one comparison), else
    :func:`quickselect`."""
    if k >= 64:
        return quickselect(x, k)
    m = k + 1
    heap = np.empty(m)
    n = 0
    for v in x:
        if n < m:  # push, sift up
            c = n
            heap[c] = v
            n += 1
            while c > 0:
                p = (c - 1) // 2
                if heap[p] >= heap[c]:
                    break
                heap[p], heap[c] = heap[c], heap[p]
                c = p
        elif v < heap[0]:  # replace the largest, sift down
            heap[0] = v
            c = 0
            while True:
                b, left = c, 2 * c + 1
                if left < m and heap[left] > heap[b]:
                    b = left
                if left + 1 < m and heap[left + 1] > heap[b]:
                    b = left + 1
                if b == c:
                    break
                heap[b], heap[c] = heap[c], heap[b]
                c = b
    return heap[0]


@numba.njit(cache=True)
def relocation(i, F, own, fused, victims, new_e, cell):  # pragma: no cover
    """Which of row i's particles :meth:`ParticleBank.apply_pmf` moves, and to which cells (edges, or with
    sub-edge bins the bins: :func:`bin_of`; ``cell`` holds the particles' cells, :func:`row_cells`).

    Fills ``victims[:moved]`` and ``new_e[:moved]`` and returns ``moved``. Victims are the particles
    with the lowest weight after eq. 28, ties to the lower index, in index order; the first particle
    of each occupied cell is never one of them. Draws nothing: :func:`relocate_row` moves them.
    """
    w = F.w
    N = w.shape[1]
    E = fused.shape[0]
    n_missing = 0
    for e in range(E):
        if own[e] <= 0 and fused[e] > 0:
            n_missing += 1
    moved = 0
    if n_missing:
        missing = np.empty(n_missing, dtype=np.int64)
        m = 0
        for e in range(E):
            if own[e] <= 0 and fused[e] > 0:
                missing[m] = e
                m += 1
        counts = np.empty(n_missing, dtype=np.int64)
        for r in range(n_missing):
            counts[r] = max(1, int(math.floor(fused[missing[r]] * N + 0.5)))
        cap = N // 2
        if counts.sum() > cap:  # too many empty edges to give each a particle: keep the heaviest ones
            order = np.argsort(-fused[missing], kind="mergesort")
            keep = np.zeros(n_missing, dtype=np.bool_)
            c = 0
            for r in range(n_missing):
                c += counts[order[r]]
                if c <= cap:
                    keep[order[r]] = True
            missing = missing[order[keep[order]]]
            counts = counts[order[keep[order]]]
        moved = int(counts.sum())
        if moved:
            post = np.empty(N)  # each particle's weight after eq. 28, in one pass with the two below
            first = np.full(E, -1, dtype=np.int64)
            n_free = 0
            for k in range(N):
                e = cell[k]
                if first[e] < 0:  # never empty a cell the fused pmf keeps: its first particle stays
                    first[e] = k
                    post[k] = np.inf
                else:
                    pk = w[i, k] * fused[e] / (own[e] if own[e] > 0 else 1.0)
                    post[k] = pk
                    if pk < np.inf:
                        n_free += 1
            moved = min(moved, n_free)
        if moved:
            thr = kth_smallest(post, moved - 1)
            n_below = 0
            for k in range(N):
                if post[k] < thr:
                    n_below += 1
            ties = moved - n_below  # particles at exactly the threshold that go too, lowest index first
            m = 0
            for k in range(N):
                if post[k] < thr or (post[k] == thr and ties > 0):
                    if post[k] == thr:
                        ties -= 1
                    victims[m] = k
                    m += 1
            m = 0
            for r in range(missing.shape[0]):
                for c in range(counts[r]):
                    if m < moved:
                        new_e[m] = missing[r]
                        m += 1
    return moved


@numba.njit(cache=True)
def relocate_row(gen, i, F, own, fused, victims, new_e, cell):  # pragma: no cover
    """:func:`relocation` for row i, then the moves themselves: each victim goes to its new cell's edge with
    weight 1, then ``random()`` per victim for its place, uniform along the cell (the whole edge, or its bin),
    then ``random()`` per victim for its speed (the draws of ``gen.random(m) * length``, ``gen.random(m) *
    vmax``), then with the destinations model ``random()`` per victim for its destination. ``cell`` (:func:`row_cells`) follows the moves. Returns the number moved."""
    edge, s, v, w, vmax = F.edge, F.s, F.v, F.w, F.vmax
    b_edge, b_start, b_len = F.bin_edge, F.bin_start, F.bin_len
    m = relocation(i, F, own, fused, victims, new_e, cell)
    for r in range(m):
        edge[i, victims[r]] = b_edge[new_e[r]]
        w[i, victims[r]] = 1.0
    for r in range(m):
        s[i, victims[r]] = b_start[new_e[r]] + gen.random() * b_len[new_e[r]]
    if F.bin_on:  # (with whole edges ``cell`` is the row of F.edge, moved already)
        for r in range(m):
            k = victims[r]
            cell[k] = bin_of(F, edge[i, k], s[i, k])
    for r in range(m):
        v[i, victims[r]] = gen.random() * vmax
    if F.nh_next.shape[0] > 0:
        for r in range(m):
            F.dest[i, victims[r]] = draw_dest(gen, F.nh_cum)
    if F.wait.shape[1] > 0:
        for r in range(m):
            F.wait[i, victims[r]] = 0.0
    return m
