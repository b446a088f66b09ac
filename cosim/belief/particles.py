"""Particle filters over the road graph: one per UAV, batched in arrays ``[U, N]`` (paper §2.1, §3.2).

State of particle k of UAV i (the paper's θ = {e, p, v}, with p in metres instead of [0, 1]):
``edge[i, k]`` (int32), ``s[i, k]`` metres along the edge's polyline, ``v[i, k]`` m/s, and a
normalised weight ``w[i, k]``.

Motion model (the target's own model): ``s += v dt``; at an edge's end the particle carries its
overshoot onto a successor drawn uniformly (``succ[succ_ptr[e] + floor(u deg[e])]``), as the target
chooses at junctions (``filter.motion = "random_turns"``, the paper's), or from the turn model
P(next | edge) of :func:`cosim.world.routes.turn_model` (``"turn_model"``: the first ``j`` with
``u < cum[succ_ptr[e] + j]``, one uniform still); the speed follows a random walk ``v += N(0, σ² dt)`` reflected into
``[0, v_max]``. A particle also *re-appears* uniformly anywhere on the network with probability
``refresh_prob`` per frame (a mixture motion model). Without it, many frames of z = 0 plus resampling
can leave no particle where the target really is, and the filter would never find it again.

Correction (eq. 3): ``w ← w p(z | x)`` with the camera likelihood of :mod:`cosim.agents.sensor`, then
normalised. If every weight collapses to zero (e.g. α = 0 and a detection with no particle in the
footprint), the filter re-seeds that UAV uniformly over the network with uniform weights and counts
the event in ``collapses`` (documented recovery, never a division by zero); the next frame corrects it.

Resampling: systematic, when N_eff = 1 / Σ w² falls below ``resample_threshold · N`` (the paper's
eq. 4 drops the square; we use the usual definition).

Edge histogram E_w(i, e) (eq. 6): the sum of the weights of the particles on each edge.

Speed: the run loop calls :meth:`ParticleBank.frame`, one compiled (numba) pass per camera frame that
predicts, corrects, resamples and histograms each UAV's row while it is in cache. The kernels draw
from the filters' ``numpy.random.Generator`` objects themselves (numba implements numpy's Generator
methods on the same bit generator, number for number), so seeding stays numpy's and a junction uniform
is drawn only for the particles that actually reach a junction in the frame. Each UAV's filter has its
own generator, so the rows of a frame run in parallel threads with a result independent of the thread
count (``COSIM_THREADS``).

The kernels take the bank as one struct (:class:`FilterArrays`: the particle arrays, the counters, the
motion model's constants and the camera occlusion), the network as another
(:class:`~cosim.world.network.NetArrays`) and a frame's footprints and likelihood factors as a third
(:class:`Look`); the row kernels (:func:`frame_row`, :func:`fuse_row`, :func:`predict_row`) are public
for the belief worker (:mod:`cosim.belief.worker`) and the ``eig`` planner's look-ahead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.bins import Bins
from cosim.belief.fusion import SHARED_SUMS_MIN_UAVS, fold_row, joint_row, sqrt_senders  # noqa: F401
from cosim.common.structs import KernelStruct, Proxy, declare
from cosim.world.buildings import sight_clear
from cosim.world.network import RoadNetwork, lut_point

_EMPTY = np.zeros(0)


def _per_uav(x, U: int) -> np.ndarray:
    """A float64 ``(U,)`` array from a scalar or an array of U values."""
    a = np.asarray(x, dtype=np.float64)
    return a if a.shape == (U,) else np.full(U, float(a))


# ------------------------------------------------------------------------------------ the structs
#: the fields of :class:`FilterArrays`, in order
FILTER_FIELDS = ("edge", "s", "v", "w", "resamples", "collapses", "vmax", "refresh_p", "threshold", "prior_cum",
                 "prior_len", "sight_on", "sight_h", "sight_x0", "sight_y0", "sight_inv", "hidden", "bin_on", "bin_ptr",
                 "bin_inv", "bin_last", "bin_edge", "bin_start", "bin_len", "turn_cum", "dest", "nh_next", "nh_cum")


class FilterArraysType(KernelStruct):
    pass


class FilterArrays(Proxy):
    """A :class:`ParticleBank` as the kernels take it: the particles ``edge`` int32 (U, N), ``s``, ``v``, ``w``
    float64 (U, N); the counters ``resamples``, ``collapses`` int64 (U,); the motion model's ``vmax``,
    ``refresh_p``, the resampling ``threshold``; the prior over the search area (``prior_cum``, ``prior_len``);
    camera occlusion (``sight_on``, the height grid ``sight_h``, ``sight_x0``, ``sight_y0``, ``sight_inv``,
    tunnel edges ``hidden``); the cells of its pmfs (:class:`cosim.belief.bins.Bins`: ``bin_on``, ``bin_ptr``,
    ``bin_inv``, ``bin_last``, ``bin_edge``, ``bin_start``, ``bin_len``; read with :func:`bin_of`); the turn
    model's cumulative P(next | edge) per successor slot ``turn_cum`` (empty: uniform turns); the destinations
    model (:func:`cosim.world.routes.destinations`): each particle's destination index ``dest`` int32 (U, N),
    the next-hop table ``nh_next`` int32 (E, D) and the destinations' cumulative weights ``nh_cum`` (D,)
    (``nh_next`` of shape (0, 0) and ``dest`` (U, 0): the model is off)."""


declare(FilterArraysType, FilterArrays, FILTER_FIELDS)

#: the fields of :class:`Look`, in order: per UAV (or per item), float64
LOOK_FIELDS = ("xy", "yaw", "half_along", "half_across", "lk_in", "lk_out", "cz")


class LookType(KernelStruct):
    pass


class Look(Proxy):
    """One camera frame's footprints and likelihood factors, per UAV: centre ``xy`` (U, 2), ``yaw``, half sizes
    ``half_along``, ``half_across``, ``lk_in`` / ``lk_out`` (:func:`cosim.agents.sensor.likelihood_factors`) and
    the camera heights ``cz`` (for occlusion). A bank owns one and fills it per frame."""


declare(LookType, Look, LOOK_FIELDS)

#: the fields of :class:`FuseScratch`, in order
FUSE_FIELDS = ("sqrt_payload", "fused", "victims", "new_e", "moved", "ok", "got")


class FuseScratchType(KernelStruct):
    pass


class FuseScratch(Proxy):
    """A comms tick's working arrays: the senders' square-root pmfs and the fused pmfs (U, E), the relocation's
    victims and their new edges (U, N), and per receiver the particles moved, whether the row kept weight and
    whether it got anything (U,)."""


declare(FuseScratchType, FuseScratch, FUSE_FIELDS)


@numba.njit(cache=True)
def make_filter_arrays(fields):  # pragma: no cover
    return FilterArrays(*fields)


@numba.njit(cache=True)
def make_look(fields):  # pragma: no cover
    return Look(*fields)


@numba.njit(cache=True)
def make_fuse_scratch(fields):  # pragma: no cover
    return FuseScratch(*fields)


@numba.njit(cache=True, inline="always")
def bin_of(F, e, s):  # pragma: no cover
    """The pmf cell of a particle ``s`` metres along edge ``e``: the edge itself, or with sub-edge bins
    (``F.bin_on``) its bin (:class:`cosim.belief.bins.Bins`)."""
    if not F.bin_on:
        return e
    j = int(s * F.bin_inv[e])
    if j > F.bin_last[e]:
        j = F.bin_last[e]
    if j < 0:
        j = 0
    return F.bin_ptr[e] + j


@numba.njit(cache=True, inline="always")
def row_cells(F, i, out):  # pragma: no cover
    """Row i's particles' pmf cells (:func:`bin_of`), N int32: with whole edges the row of ``F.edge`` itself (a
    view, so it follows the particles' moves), else each particle's bin written into ``out`` (N int32).

    The kernels look the cells up in one pass and then scatter into a histogram in another: a scatter whose
    index needs the bin arithmetic stalls on each store (the next load cannot pass a store whose address is
    not known yet), and the two passes take less than half the time of one (downtown, 25 m bins). The sums
    are the same, in the same order."""
    if not F.bin_on:
        return F.edge[i]
    edge, s = F.edge, F.s
    for k in range(edge.shape[1]):
        out[k] = bin_of(F, edge[i, k], s[i, k])
    return out


# ------------------------------------------------------------------------------------ the kernels
@numba.njit(cache=True, inline="always")
def uniform_point(gen, cum_len, length):  # pragma: no cover
    """One point uniform over the network's length: (edge, s). One ``random()`` draw."""
    g = gen.random() * cum_len[-1]
    e = np.searchsorted(cum_len, g, side="right")
    if e > cum_len.shape[0] - 1:
        e = cum_len.shape[0] - 1
    ss = g - (cum_len[e] - length[e])
    return e, min(max(ss, 0.0), length[e])


#: the destinations model: a particle with no route to its destination draws again at most this often, then
#: takes a uniform turn (cosim.world.routes: a net where some destinations cannot be reached from some edges)
MAX_DEST_DRAWS = 64


@numba.njit(cache=True, inline="always")
def draw_dest(gen, nh_cum):  # pragma: no cover
    """A destination index drawn with the destinations' weights: one ``random()``, the first j with
    ``u < nh_cum[j]``."""
    j = np.searchsorted(nh_cum, gen.random(), side="right")
    return min(j, nh_cum.shape[0] - 1)


@numba.njit(cache=True)
def prior_row(gen, i, F):  # pragma: no cover
    """Row i to the uniform prior: ``random(N)`` positions, then ``random(N)`` speeds (then with the
    destinations model ``random(N)`` destinations, :func:`draw_dest`), weights 1/N."""
    edge, s, v, w, cum, lens, vmax = F.edge, F.s, F.v, F.w, F.prior_cum, F.prior_len, F.vmax
    N = edge.shape[1]
    for k in range(N):
        e, ss = uniform_point(gen, cum, lens)
        edge[i, k] = e
        s[i, k] = ss
    for k in range(N):
        v[i, k] = gen.random() * vmax
    if F.nh_next.shape[0] > 0:
        for k in range(N):
            F.dest[i, k] = draw_dest(gen, F.nh_cum)
    for k in range(N):
        w[i, k] = 1.0 / N


@numba.njit(cache=True)
def predict_row(gen, i, edge, s, v, who, dt, vmax, sigma_sqrt_dt, refresh_p, turn_cum, dest, nh_next, nh_cum,
                net):  # pragma: no cover
    """Road-graph motion of row i of ``edge, s, v`` (and with the destinations model, ``nh_next`` not empty,
    ``dest``) in place (see :meth:`ParticleBank.predict` for the draws).

    ``who`` is scratch of N int64: first the particles past their edge's end, then the ones that re-appear.
    """
    length, succ_ptr, succ, deg = net.length, net.succ_ptr, net.succ, net.deg
    N = edge.shape[1]
    m = 0
    turn = turn_cum.shape[0] > 0
    to_dest = nh_next.shape[0] > 0
    noise = sigma_sqrt_dt > 0.0
    for k in range(N):
        vv = v[i, k]
        if noise:
            vv = abs(vv + gen.standard_normal() * sigma_sqrt_dt)  # reflect at 0
            if vv > vmax:
                vv = 2.0 * vmax - vv  # reflect at v_max
            vv = min(max(vv, 0.0), vmax)
            v[i, k] = vv
        ss = s[i, k] + vv * dt
        s[i, k] = ss
        if ss > length[edge[i, k]]:
            who[m] = k
            m += 1
    for r in range(m):  # particles past their edge's end: one uniform each, in particle order
        k = who[r]
        e = edge[i, k]
        ss = s[i, k]
        if to_dest:  # the fastest route to its destination; a new one on arrival or without a route
            j = dest[i, k]
            while ss > length[e]:
                ss -= length[e]
                nx = nh_next[e, j]
                tries = 0
                while nx < 0 and tries < MAX_DEST_DRAWS:
                    j = draw_dest(gen, nh_cum)
                    nx = nh_next[e, j]
                    tries += 1
                if nx < 0:  # no destination it drew can be reached from here: a uniform turn
                    d = deg[e]
                    q = int(gen.random() * d)
                    nx = succ[succ_ptr[e] + min(q, d - 1)]
                e = nx
            dest[i, k] = j
            edge[i, k] = e
            s[i, k] = ss
            continue
        u = gen.random()
        while ss > length[e]:
            ss -= length[e]
            d = deg[e]
            if turn:  # the turn model: the slot whose cumulative interval holds u
                p0 = succ_ptr[e]
                j = 0
                while j < d - 1 and u >= turn_cum[p0 + j]:
                    j += 1
                lo = turn_cum[p0 + j - 1] if j > 0 else 0.0
                u = min(max((u - lo) / (turn_cum[p0 + j] - lo), 0.0), 1.0 - 1e-16)  # again uniform, independent
            else:
                x = u * d
                j = int(x)
                if j >= d:
                    j = d - 1
                u = x - j  # the remainder is again uniform and independent of j: the next junction's
            e = succ[succ_ptr[e] + j]
        edge[i, k] = e
        s[i, k] = ss
    if refresh_p > 0.0:  # i.i.d. Bernoulli(p) per particle, by geometric gaps between the chosen ones
        cum_len = net.cum_len
        m = 0
        k = -1
        while True:
            k += gen.geometric(refresh_p)
            if k >= N:
                break
            who[m] = k
            m += 1
        for r in range(m):
            e, ss = uniform_point(gen, cum_len, length)
            edge[i, who[r]] = e
            s[i, who[r]] = ss
        for r in range(m):
            v[i, who[r]] = gen.random() * vmax
        if to_dest:
            for r in range(m):
                dest[i, who[r]] = draw_dest(gen, nh_cum)


@numba.njit(cache=True)
def observe_row(i, F, near, net, cx, cy, cos_yaw, sin_yaw, half_along, half_across, lk_in, lk_out,
                cz):  # pragma: no cover
    """Multiply row i's weights by the camera likelihood in place; returns their new sum.

    Only particles on edges whose lookup-table box comes within the footprint's circumradius of its
    centre are located (``near``, scratch of E booleans); the others are outside for certain. With
    camera occlusion (``F.sight_on``) a particle in the footprint counts as inside only when its edge is not
    in a tunnel (``F.hidden``) and the ray to the camera at height ``cz`` clears the buildings.
    """
    edge, s, w, bbox = F.edge, F.s, F.w, net.bbox
    sight_on, hidden, sh, sx0, sy0, sinv = F.sight_on, F.hidden, F.sight_h, F.sight_x0, F.sight_y0, F.sight_inv
    N = edge.shape[1]
    r = math.sqrt(half_along * half_along + half_across * half_across) * (1.0 + 1e-9) + 1e-9
    for e in range(bbox.shape[0]):
        gx = max(bbox[e, 0] - cx, 0.0, cx - bbox[e, 2])
        gy = max(bbox[e, 1] - cy, 0.0, cy - bbox[e, 3])
        near[e] = gx * gx + gy * gy <= r * r
    acc = 0.0
    for k in range(N):
        e = edge[i, k]
        inside = False
        if near[e]:
            x, y = lut_point(net, e, s[i, k])
            dx = x - cx
            dy = y - cy
            a = dx * cos_yaw + dy * sin_yaw
            b = -dx * sin_yaw + dy * cos_yaw
            inside = abs(a) <= half_along and abs(b) <= half_across
            if inside and sight_on:
                inside = not hidden[e] and sight_clear(x, y, cx, cy, cz, sh, sx0, sy0, sinv)
        ww = w[i, k] * (lk_in if inside else lk_out)
        w[i, k] = ww
        acc += ww
    return acc


@numba.njit(cache=True)
def observe_items(rows, F, net, look, cos_yaw, sin_yaw):  # pragma: no cover
    """Item k: multiply row ``rows[k]``'s weights by the likelihood of footprint k of ``look`` (with its
    heading's ``cos_yaw[k]``, ``sin_yaw[k]``) and normalise the row; returns which items left the row with
    weight (False: every weight vanished)."""
    w = F.w
    N = w.shape[1]
    near = np.empty(net.bbox.shape[0], dtype=np.bool_)
    ok = np.ones(rows.shape[0], dtype=np.bool_)
    for k in range(rows.shape[0]):
        i = rows[k]
        tot = observe_row(i, F, near, net, look.xy[k, 0], look.xy[k, 1], cos_yaw[k], sin_yaw[k], look.half_along[k],
                          look.half_across[k], look.lk_in[k], look.lk_out[k], look.cz[k])
        if tot > 0.0 and np.isfinite(tot):
            for q in range(N):
                w[i, q] = w[i, q] / tot
        else:
            ok[k] = False
    return ok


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
def scale_to_pmf(i, F, fused, hist, own, cell):  # pragma: no cover
    """Scale row i's weights so each cell's particles sum to ``fused[b]`` (cells with no particle get
    nothing), renormalise, and write the row's histogram (over the cells: :func:`bin_of`) into ``hist``. False
    if nothing is left.

    ``own`` is the row's current histogram, or empty to count it here; ``cell`` its particles' cells
    (:func:`row_cells`)."""
    w = F.w
    N = w.shape[1]
    E = fused.shape[0]
    if own.shape[0] == E:
        for e in range(E):
            hist[e] = own[e]
    else:
        for e in range(E):
            hist[e] = 0.0
        for k in range(N):
            hist[cell[k]] += w[i, k]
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
    return m


#: what :func:`fuse_row` does before eq. 28: the sequential fold, the joint barycentre, or nothing (the fused
#: pmfs are given, :meth:`ParticleBank.apply_pmfs`)
FOLD, JOINT, GIVEN = 0, 1, 2


@numba.njit(cache=True)
def fuse_row(gen, i, mode, F, net, pmf, delivered, X, acc):  # pragma: no cover
    """Row i's part of a comms tick: its fused pmf (mode FOLD: the sequential fold, JOINT: the joint
    barycentre, into ``X.fused[i]``; GIVEN: ``X.fused[i]`` as it is, for the rows with ``X.got[i]``), then
    eq. 28 with the relocation (:func:`relocate_row`, drawing from ``gen``) and the scaling
    (:func:`scale_to_pmf`, the new histogram into ``pmf[i]``). Reads ``pmf`` only in row i, so rows may run
    in any order; ``acc`` is scratch of E floats."""
    fused, got, moved, ok = X.fused, X.got, X.moved, X.ok
    if mode == FOLD:
        got[i] = fold_row(i, pmf, X.sqrt_payload, delivered, fused)
    elif mode == JOINT:
        got[i] = joint_row(i, pmf, X.sqrt_payload, delivered, fused, acc)
    moved[i] = 0
    ok[i] = True
    if got[i]:
        cell = row_cells(F, i, np.empty(F.edge.shape[1], dtype=F.edge.dtype))
        moved[i] = relocate_row(gen, i, F, pmf[i], fused[i], X.victims[i], X.new_e[i], cell)
        ok[i] = scale_to_pmf(i, F, fused[i], pmf[i], pmf[i] if moved[i] == 0 else np.zeros(0), cell)


@numba.njit(cache=True)
def fuse_rows(gens, mode, F, net, pmf, payload, delivered, X):  # pragma: no cover
    """:func:`fuse_row` for every row, one after another, after the senders' square roots (FOLD, JOINT)."""
    if mode != GIVEN:
        sqrt_senders(payload, delivered, X.sqrt_payload)
    acc = np.empty(pmf.shape[1])
    for i in range(F.edge.shape[0]):
        fuse_row(gens[i], i, mode, F, net, pmf, delivered, X, acc)


@numba.njit(cache=True, parallel=True)
def fuse_rows_par(gens, mode, F, net, pmf, payload, delivered, X):  # pragma: no cover
    """:func:`fuse_rows` with rows in parallel threads: row i reads the shared square roots and its own row,
    writes only its own slices and draws only from ``gens[i]``, so the result is the same for any thread
    count."""
    if mode != GIVEN:
        sqrt_senders(payload, delivered, X.sqrt_payload)
    for q in numba.prange(F.edge.shape[0]):
        i = np.int64(q)
        acc = np.empty(pmf.shape[1])
        fuse_row(gens[i], i, mode, F, net, pmf, delivered, X, acc)


def _row_generators(rng, U: int) -> list[np.random.Generator]:
    """The rows' generators: ``rng`` itself if it is a sequence of U generators, else ``rng.spawn(U)``."""
    if isinstance(rng, np.random.Generator):
        return list(rng.spawn(U))
    gens = list(rng)
    if len(gens) != U or not all(isinstance(g, np.random.Generator) for g in gens):
        raise ValueError(f"rng: need one numpy Generator or a sequence of {U} (one per UAV), got {rng!r}")
    return gens


#: teams at least this large run their rows in parallel threads (the camera frame, the fold, eq. 28's
#: reweighting and the relocation), when there is more than one thread; every row kernel gives the same
#: result on any thread count
PARALLEL_MIN_UAVS = 2


def parallel_rows(U: int) -> bool:
    """Whether a team of ``U`` runs the row-parallel kernels: more than one row, and more than one thread."""
    return U >= PARALLEL_MIN_UAVS and numba.get_num_threads() > 1


@numba.njit(cache=True)
def sum_sq(w):  # pragma: no cover
    out = np.zeros(w.shape[0])
    for i in range(w.shape[0]):
        acc = 0.0
        for k in range(w.shape[1]):
            acc += w[i, k] * w[i, k]
        out[i] = acc
    return out


@numba.njit(cache=True)
def predict(gens, F, who, dt, sigma_sqrt_dt, net):  # pragma: no cover
    for i in range(F.edge.shape[0]):
        predict_row(gens[i], i, F.edge, F.s, F.v, who, dt, F.vmax, sigma_sqrt_dt, F.refresh_p, F.turn_cum, F.dest,
                    F.nh_next, F.nh_cum, net)


@numba.njit(cache=True)
def frame_row(gen, i, F, hist, net, look, dt, sigma_sqrt_dt, observe):  # pragma: no cover
    """One camera frame of row i, drawing only from ``gen`` (the row's generator) and touching only row
    i's slices: predict, correct, resample when due, histogram (see :meth:`ParticleBank.frame`)."""
    edge, s, w, threshold = F.edge, F.s, F.w, F.threshold
    N = edge.shape[1]
    who = np.empty(N, dtype=np.int64)
    cells = np.empty(N, dtype=edge.dtype)
    predict_row(gen, i, edge, s, F.v, who, dt, F.vmax, sigma_sqrt_dt, F.refresh_p, F.turn_cum, F.dest, F.nh_next,
                F.nh_cum, net)
    done = False
    if observe:
        near = np.empty(net.bbox.shape[0], dtype=np.bool_)
        tot = observe_row(i, F, near, net, look.xy[i, 0], look.xy[i, 1], math.cos(look.yaw[i]), math.sin(look.yaw[i]),
                          look.half_along[i], look.half_across[i], look.lk_in[i], look.lk_out[i], look.cz[i])
        if tot > 0.0 and np.isfinite(tot):
            for e in range(hist.shape[1]):
                hist[i, e] = 0.0
            sq = 0.0
            cell = row_cells(F, i, cells)
            for k in range(N):
                ww = w[i, k] / tot
                w[i, k] = ww
                sq += ww * ww
                hist[i, cell[k]] += ww
            done = True
            if 1.0 / sq < threshold * N:
                systematic_row(i, gen.random(), F, who, np.empty(N, dtype=edge.dtype), np.empty(N), np.empty(N))
                F.resamples[i] += 1
                done = False
        else:  # every weight vanished: start afresh, uniform (the likelihood was of the old positions)
            prior_row(gen, i, F)
            F.collapses[i] += 1
    if not done:
        for e in range(hist.shape[1]):
            hist[i, e] = 0.0
        cell = row_cells(F, i, cells)
        for k in range(N):
            hist[i, cell[k]] += w[i, k]


@numba.njit(cache=True)
def frame(gens, F, hist, net, look, dt, sigma_sqrt_dt, observe):  # pragma: no cover
    """One camera frame of every filter, row after row (:func:`frame_row` with row i's generator)."""
    for i in range(F.edge.shape[0]):
        frame_row(gens[i], i, F, hist, net, look, dt, sigma_sqrt_dt, observe)


@numba.njit(cache=True, parallel=True)
def frame_par(gens, F, hist, net, look, dt, sigma_sqrt_dt, observe):  # pragma: no cover
    """:func:`frame` with rows in parallel threads: row i draws only from its own generator and writes only
    its own slices, so the result is the same for any thread count and any order of the rows."""
    for q in numba.prange(F.edge.shape[0]):
        i = np.int64(q)
        frame_row(gens[i], i, F, hist, net, look, dt, sigma_sqrt_dt, observe)


class ParticleBank:
    """All UAVs' particle filters.

    Parameters
    ----------
    net : road network.
    n_uavs, n_particles : U, N.
    max_speed_mps : the target's maximum speed (known to the filters).
    speed_noise_mps : σ of the speed random walk, m/s per sqrt(s).
    refresh_prob : per-particle, per-frame probability of re-appearing uniformly on the network.
    rng : the filters' random streams: a sequence of U generators (row i draws only from ``rng[i]``), or
        one generator, whose ``spawn(U)`` children are then the rows' streams. Because each row has its own
        stream, the rows can run in parallel threads and a result never depends on the thread count.
    bins : the cells of the pmfs (:class:`cosim.belief.bins.Bins`): None for whole edges. Every pmf the bank
        makes or takes (:meth:`frame`, :meth:`histogram`, :meth:`apply_pmfs`, :meth:`fuse_inboxes`) is over
        its ``bins.n`` cells; :meth:`edge_pmf` sums them per edge.
    """

    def __init__(self, net: RoadNetwork, n_uavs: int, n_particles: int, *, max_speed_mps: float,
                 speed_noise_mps: float = 1.0, refresh_prob: float = 0.0, resample_threshold: float = 0.5,
                 rng: np.random.Generator | Sequence[np.random.Generator], bins: Bins | None = None,
                 turn_cum: np.ndarray | None = None, next_hop=None):
        self.net = net
        #: the motion model's turns: None uniform (the paper), else a turn model's ``cum`` (slots of net.succ)
        self.turn_cum = np.zeros(0) if turn_cum is None else np.ascontiguousarray(turn_cum, dtype=np.float64)
        if self.turn_cum.shape[0] not in (0, net.succ.shape[0]):
            raise ValueError(f"turn_cum: {self.turn_cum.shape[0]} slots, the network has {net.succ.shape[0]} turns")
        #: the destinations model: a :class:`cosim.world.routes.NextHopTable` of ``net``, or None
        self.next_hop = next_hop
        if next_hop is not None:
            if self.turn_cum.shape[0]:
                raise ValueError("turn_cum and next_hop: one motion model at a time")
            if next_hop.next_edge.shape[0] != net.n_edges:
                raise ValueError(f"next_hop: made for {next_hop.next_edge.shape[0]} edges, the network has "
                                 f"{net.n_edges}")
            self._nh_next = np.ascontiguousarray(next_hop.next_edge, dtype=np.int32)
            self._nh_cum = np.ascontiguousarray(next_hop.dest_cum, dtype=np.float64)
        else:
            self._nh_next, self._nh_cum = np.zeros((0, 0), dtype=np.int32), np.zeros(0)
        self.bins = Bins(net) if bins is None else bins  #: the pmfs' cells
        if self.bins.n_edges != net.n_edges:
            raise ValueError(f"bins: made for {self.bins.n_edges} edges, the network has {net.n_edges}")
        self.n_bins = self.bins.n  #: B, the length of every pmf the bank makes or takes
        self.U = int(n_uavs)
        self.N = int(n_particles)
        self.vmax = float(max_speed_mps)
        self.sigma = float(speed_noise_mps)
        self.refresh_prob = float(refresh_prob)
        self.resample_threshold = float(resample_threshold)
        self.rngs = _row_generators(rng, self.U)
        self.gens = numba.typed.List(self.rngs)  # what the kernels take (cheaper to pass than a Generator)
        # the prior (and a collapsed filter's restart) covers the search area; refresh the whole network
        self._prior_len = np.ascontiguousarray(net.area_length, dtype=np.float64)
        self._prior_cum = np.cumsum(self._prior_len)
        self._state = {"edge": np.empty((self.U, self.N), dtype=np.int32), "s": np.empty((self.U, self.N)),
                       "v": np.empty((self.U, self.N)), "w": np.full((self.U, self.N), 1.0 / self.N),
                       "resamples": np.zeros(self.U, dtype=np.int64), "collapses": np.zeros(self.U, dtype=np.int64),
                       "dest": np.zeros((self.U, self.N if next_hop is not None else 0), dtype=np.int32)}
        self._who = np.empty(self.N, dtype=np.int64)  # scratch of the kernels (particle indices of a row)
        #: run the rows of the comms ticks' kernels (and of :meth:`frame` by default) in parallel threads: None
        #: for :func:`parallel_rows`; the belief backend sets it (the result is the same either way)
        self.parallel: bool | None = None
        #: this frame's footprints and likelihood factors (:meth:`frame` fills them; the belief worker too)
        self.look_arrays = tuple(np.zeros((self.U, 2)) if f == "xy" else np.zeros(self.U) for f in LOOK_FIELDS)
        self.look = make_look(self.look_arrays)
        self._items = None  # (capacity, arrays, Look) of observe_items, made on first use
        self._scratch = None  # the FuseScratch of the comms ticks, made on first use
        self.set_sight(None)
        self.uniform_prior()

    # the particle arrays and counters: fixed arrays (the kernels' struct holds them); assigning writes in place
    def _get(name):  # noqa: N805 - a property factory in the class body
        def get(self) -> np.ndarray:
            return self._state[name]

        def put(self, value) -> None:
            self._state[name][...] = value

        return property(get, put, doc=f"``{name}`` of every UAV's filter (assigning to it writes in place)")

    edge, s, v, w = _get("edge"), _get("s"), _get("v"), _get("w")
    resamples, collapses = _get("resamples"), _get("collapses")
    #: with the destinations model each particle's destination: an index into ``next_hop.dest`` (U, N); (U, 0)
    #: without the model
    dest = _get("dest")
    del _get

    def set_sight(self, grid=None, hidden: np.ndarray | None = None, default_z_m: float = 0.0) -> None:
        """Camera occlusion (``camera.occlusion``): ``grid`` a :class:`cosim.world.buildings.HeightGrid`,
        ``hidden`` bool (E,) edges in tunnels; a particle in a footprint then counts as inside only if the
        camera sees it. ``default_z_m``: the camera height of frames that carry none. None: no occlusion."""
        self.sight = (grid, hidden, float(default_z_m))  #: what set_sight was given (to give another bank the same)
        if grid is None:
            sight = (False, np.zeros((1, 1), dtype=np.float32), 0.0, 0.0, 1.0, np.zeros(self.net.n_edges, bool))
        else:
            hid = np.zeros(self.net.n_edges, bool) if hidden is None else np.ascontiguousarray(hidden, dtype=np.bool_)
            sight = (True, *grid.args(), hid)
        self.sight_default_z = float(default_z_m)
        #: the bank as the kernels take it (:class:`FilterArrays`)
        #: the fields of :attr:`arrays` (to build another struct over the same arrays: the belief worker's own)
        self.arrays_fields = (self.edge, self.s, self.v, self.w, self.resamples, self.collapses, self.vmax,
                              self.refresh_prob, self.resample_threshold, self._prior_cum, self._prior_len, *sight,
                              *self.bins.fields, self.turn_cum, self.dest, self._nh_next, self._nh_cum)
        self.arrays = make_filter_arrays(self.arrays_fields)

    def _parallel(self) -> bool:
        return parallel_rows(self.U) if self.parallel is None else bool(self.parallel)

    def _cz(self, z, n: int) -> np.ndarray:
        if z is None:
            return np.full(n, self.sight_default_z)
        return _per_uav(z, n) if np.ndim(z) == 0 else np.ascontiguousarray(z, dtype=np.float64).reshape(n)

    def fill_look(self, likelihood, uav_xy, yaw, half_along, half_across, uav_z) -> None:
        """Write a frame's footprints and likelihood factors into :attr:`look` (``likelihood`` None: the cameras
        are off and only ``uav_z`` matters)."""
        xy, yaw_, ha, hc, lk_in, lk_out, cz = self.look_arrays
        U = self.U
        if likelihood is None:
            for a in (xy, yaw_, ha, hc, lk_in, lk_out):
                a[...] = 0.0
        else:
            xy[:] = np.asarray(uav_xy, dtype=np.float64).reshape(U, 2)
            yaw_[:] = yaw
            ha[:], hc[:] = half_along, half_across
            lk_in[:], lk_out[:] = likelihood
        cz[:] = self._cz(uav_z, U)

    # ---------------------------------------------------------------- prior
    def _uniform_positions(self, gen: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` points drawn from ``gen`` uniformly over the search area's roads (the whole network's without
        one): (edge, s)."""
        g = gen.random(n) * self._prior_cum[-1]
        e = np.searchsorted(self._prior_cum, g, side="right")
        e = np.minimum(e, self.net.n_edges - 1)
        start = self._prior_cum[e] - self._prior_len[e]
        s = np.clip(g - start, 0.0, self._prior_len[e])
        return e.astype(np.int32), s

    def uniform_prior(self, uav: int | None = None) -> None:
        """Reset UAV ``uav`` (or all) to the uniform prior over the search area's length
        (:attr:`~cosim.world.network.RoadNetwork.in_area`: the whole network without a search area)."""
        for i in range(self.U) if uav is None else (int(uav),):
            gen = self.rngs[i]  # ``random(N)`` positions, then ``random(N)`` speeds (as a collapsed frame does)
            self.edge[i], self.s[i] = self._uniform_positions(gen, self.N)
            self.v[i] = gen.random(self.N) * self.vmax
            if self.next_hop is not None:  # then ``random(N)`` destinations (:func:`draw_dest`)
                j = np.searchsorted(self._nh_cum, gen.random(self.N), side="right")
                self.dest[i] = np.minimum(j, self._nh_cum.shape[0] - 1)
            self.w[i] = 1.0 / self.N

    # -------------------------------------------------------------- predict
    def predict(self, dt: float) -> None:
        """Propagate every particle ``dt`` seconds with the road-graph motion model.

        Random numbers: row i draws from its own generator ``rngs[i]``, in this order:
        ``standard_normal(N)`` for the speeds (if σ > 0); one ``random()`` for each particle that
        passed its edge's end, in particle order (when a particle crosses several junctions in one
        frame the fractional remainder ``u·deg − j`` serves as the next uniform, which is again
        uniform and independent of the choice ``j``); then, if ``refresh_prob > 0``, the particles that
        re-appear: ``geometric(p)`` gaps between them (each particle independently with probability p;
        the draw that passes the row's end is the last), ``random()`` for each one's position, then
        ``random()`` for each one's speed.

        With the destinations model (``next_hop``) a particle past its edge's end draws no uniform for its
        turn: it takes the next hop towards its destination; on arriving there, or where the table has no
        route, it draws a new destination (``random()``, :func:`draw_dest`) until one has a route (at most
        :data:`MAX_DEST_DRAWS` times, then ``random()`` for a uniform turn). Re-appearing particles draw a
        destination after their speeds.
        """
        predict(self.gens, self.arrays, self._who, float(dt), self._sigma_sqrt(dt), self.net.arrays)

    def _sigma_sqrt(self, dt: float) -> float:
        return self.sigma * math.sqrt(dt) if self.sigma > 0 else 0.0

    # ---------------------------------------------------------------- frame
    def frame(self, dt: float, likelihood: tuple[np.ndarray, np.ndarray] | None = None,
              uav_xy: np.ndarray | None = None, yaw: np.ndarray | None = None, half_along=None,
              half_across=None, uav_z=None, parallel: bool | None = None) -> np.ndarray:
        """One camera frame of every filter in one compiled pass; returns the edge pmfs ``(U, E)``.

        ``likelihood`` is ``(lk_in, lk_out)`` per UAV, the camera model's p(z | inside / outside the
        footprint) for this frame's detections (:func:`cosim.agents.sensor.likelihood_factors`).
        Row after row: :meth:`predict` (``dt``), then, when ``likelihood`` is given, the camera correction of
        :meth:`observe` (with its collapse recovery) and systematic resampling when due (one
        ``random()`` for the row), then the row's edge histogram (eq. 6). For one UAV it equals
        ``predict``, ``observe``, ``resample_if_needed`` and ``histogram`` called in turn, draw for
        draw; with several UAVs, too, since each row draws only from its own generator. With ``parallel``
        (default: :attr:`parallel`) the rows run in parallel threads; the result is the same.
        Without ``likelihood`` (camera off) the filters only predict.
        """
        hist = np.empty((self.U, self.n_bins))
        self.fill_look(likelihood, uav_xy, yaw, half_along, half_across, uav_z)
        par = self._parallel() if parallel is None else parallel
        (frame_par if par else frame)(self.gens, self.arrays, hist, self.net.arrays, self.look, float(dt),
                                      self._sigma_sqrt(dt), likelihood is not None)
        return hist

    # --------------------------------------------------------------- update
    def positions(self) -> np.ndarray:
        """Ground points ``(U, N, 2)`` of all particles."""
        return self.net.positions(self.edge, self.s)

    def observe(self, likelihood: tuple[np.ndarray, np.ndarray], uav_xy: np.ndarray, yaw: np.ndarray,
                half_along: np.ndarray, half_across: np.ndarray, uav_z=None) -> None:
        """Camera correction of every filter in one pass (eq. 3 with eq. 30-33).

        Equivalent to ``update(Cameras.likelihood(z, in_footprint(positions(), ...)))`` without the
        ``(U, N)`` temporaries: a particle inside UAV i's footprint is weighted by ``lk_in[i]``, one
        outside by ``lk_out[i]`` (``likelihood`` = :func:`cosim.agents.sensor.likelihood_factors`);
        then weights are renormalised (a row whose weights all vanish restarts from the prior, counted in
        ``collapses``).
        """
        U = self.U
        self.observe_items(np.arange(U), likelihood, np.asarray(uav_xy, dtype=np.float64).reshape(U, 2), yaw,
                           np.broadcast_to(np.asarray(half_along, dtype=np.float64), (U,)),
                           np.broadcast_to(np.asarray(half_across, dtype=np.float64), (U,)), uav_z)

    def observe_items(self, rows, likelihood: tuple[np.ndarray, np.ndarray], xy: np.ndarray, yaw: np.ndarray,
                      half_along: np.ndarray, half_across: np.ndarray, z=None) -> np.ndarray:
        """Camera frames applied to chosen rows, in order, in one compiled call (eq. 3 per frame).

        Item k multiplies row ``rows[k]``'s weights by the likelihood of one footprint (centre ``xy[k]``,
        ``yaw[k]``, half sizes) and detection (``likelihood`` = per-item ``(lk_in, lk_out)``), then
        normalises that row. A row whose weights all vanish restarts from the prior (counted in
        ``collapses``). Fusion rules that exchange camera frames use it (no predict, no resampling).
        Returns the rows touched, sorted.
        """
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        K = rows.size
        if K == 0:
            return rows
        if self._items is None or self._items[0] < K:  # per-item buffers, grown as needed
            cap = max(K, 2 * self.U)
            arrays = tuple(np.zeros((cap, 2)) if f == "xy" else np.zeros(cap) for f in LOOK_FIELDS)
            self._items = (cap, arrays, make_look(arrays))
        _, (bxy, byaw, bha, bhc, bin_, bout, bcz), look = self._items
        yaw = np.asarray(yaw, dtype=np.float64)
        bxy[:K] = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        bha[:K], bhc[:K] = half_along, half_across
        bin_[:K], bout[:K] = likelihood
        bcz[:K] = self._cz(z, K)
        ok = observe_items(rows, self.arrays, self.net.arrays, look, np.cos(yaw), np.sin(yaw))
        for i in np.unique(rows[~ok]):
            self.collapses[i] += 1
            self.uniform_prior(int(i))
        return np.unique(rows)

    def update(self, likelihood: np.ndarray) -> None:
        """Bayes correction (eq. 3) with ``likelihood (U, N)``; recovers from weight collapse."""
        self.w *= likelihood
        tot = self.w.sum(axis=1)
        bad = ~(tot > 0) | ~np.isfinite(tot)
        if bad.any():
            for i in np.nonzero(bad)[0]:
                self.collapses[i] += 1
                self.uniform_prior(int(i))  # the likelihood was of the old positions: start afresh, uniform
            tot = np.where(bad, 1.0, tot)
        self.w /= tot[:, None]

    def n_eff(self) -> np.ndarray:
        """1 / Σ w² per UAV (summed in particle order, as :meth:`frame` does)."""
        return 1.0 / sum_sq(self.w)

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the UAVs whose N_eff < threshold · N; returns which resampled."""
        need = self.n_eff() < self.resample_threshold * self.N
        rows = np.nonzero(need)[0]
        if rows.size == 0:
            return need
        u0 = np.array([self.rngs[i].random() for i in rows])
        systematic(rows.astype(np.int64), u0, self.arrays)
        self.w[rows] = 1.0 / self.N
        self.resamples[rows] += 1
        return need

    # ------------------------------------------------------------ histogram
    def histogram(self) -> np.ndarray:
        """The pmfs of all UAVs over the cells, ``(U, B)``: the edge pmfs E_w(i, e) of eq. 6, or with sub-edge bins
        the same sums per bin."""
        B = self.n_bins
        flat = self.bins.of(self.edge, self.s) + (np.arange(self.U, dtype=np.int64) * B)[:, None]
        return np.bincount(flat.ravel(), weights=self.w.ravel(), minlength=self.U * B).reshape(self.U, B)

    def histogram_one(self, i: int) -> np.ndarray:
        """Row ``i`` of :meth:`histogram`."""
        return np.bincount(self.bins.of(self.edge[i], self.s[i]), weights=self.w[i], minlength=self.n_bins)

    def edge_pmf(self, pmf: np.ndarray) -> np.ndarray:
        """The edge pmfs ``(..., E)`` of pmfs over the cells ``(..., B)`` (the same array with whole edges)."""
        return self.bins.to_edges(pmf)

    # --------------------------------------------------------------- fusion
    @property
    def scratch(self) -> "FuseScratch":
        """The comms ticks' working arrays (:class:`FuseScratch`; the belief worker shares them)."""
        if self._scratch is None:
            U, E, N = self.U, self.n_bins, self.N
            self._scratch_arrays = (np.empty((U, E)), np.empty((U, E)), np.empty((U, N), dtype=np.int64),
                                    np.empty((U, N), dtype=self.edge.dtype), np.zeros(U, dtype=np.int64),
                                    np.ones(U, dtype=np.bool_), np.zeros(U, dtype=np.bool_))
            self._scratch = make_fuse_scratch(self._scratch_arrays)
        return self._scratch

    @property
    def scratch_arrays(self) -> tuple:
        """The numpy arrays of :attr:`scratch`, in :data:`FUSE_FIELDS` order."""
        self.scratch  # noqa: B018 - made on first use
        return self._scratch_arrays

    def apply_pmf(self, i: int, fused: np.ndarray, own: np.ndarray | None = None,
                  out: np.ndarray | None = None) -> int:
        """Reweight UAV ``i``'s particles so its histogram equals ``fused`` (eq. 28), over the cells (edges, or
        with sub-edge bins the bins).

        ``w_k ← w_k F(e_k) / E_w(i, e_k)``, with ``own`` = E_w(i, ·), the row's current histogram
        (:meth:`histogram_one` if not given). Mass that ``fused`` puts on cells where UAV i has no
        particle would vanish under eq. 28, so particles are moved there (uniform along the cell):
        the lowest-weight particles are relocated, each new cell getting about ``F(e) N`` of them (at
        least one), and every cell's particles are finally scaled to sum to ``F(e)``. Returns the
        number of particles relocated; the row's new histogram is written into ``out`` if given.
        """
        own = np.ascontiguousarray(self.histogram_one(i) if own is None else own, dtype=np.float64)
        fused = np.ascontiguousarray(fused, dtype=np.float64)
        hist = np.empty(self.n_bins) if out is None else out
        cell = row_cells(self.arrays, int(i), np.empty(self.N, dtype=self.edge.dtype))
        moved = relocate_row(self.rngs[i], int(i), self.arrays, own, fused, self._who,
                             np.empty(self.N, dtype=self.edge.dtype), cell)
        # scale each edge's particles to sum to fused(e); within an edge the weights keep their ratios
        # (the histogram passed in is the row's when no particle moved)
        if not scale_to_pmf(i, self.arrays, fused, hist, _EMPTY if moved else own, cell):  # nothing left
            self.collapses[i] += 1
            self.uniform_prior(i)
            hist[:] = self.histogram_one(i)
        return moved

    def apply_pmfs(self, fused: np.ndarray, rows: np.ndarray, pmf: np.ndarray) -> np.ndarray:
        """:meth:`apply_pmf` for every UAV i with ``rows[i]``, in one compiled call (the same draws: each row
        draws only from its own generator); ``pmf (U, E)`` holds the UAVs' current histograms and receives the
        new ones. Returns the number of particles relocated per UAV."""
        self.scratch_arrays[1][:] = fused  # X.fused: the targets
        self.scratch_arrays[6][:] = np.asarray(rows, dtype=np.bool_).reshape(self.U)  # X.got: who takes them
        return self._post_fusion(GIVEN, pmf, _NO_PAYLOAD, _NO_DELIVERY)[0]

    def fuse_inboxes(self, pmf: np.ndarray, payload: np.ndarray, delivered: np.ndarray,
                     joint: bool = False) -> np.ndarray:
        """A comms tick of the Hellinger rules in one compiled pass: every receiver's fused pmf
        (:func:`cosim.belief.fusion.fuse_inboxes`: the sequential fold of eq. 27, or with ``joint`` the
        barycentre of its own pmf and all its messages), then eq. 28 (:meth:`apply_pmfs`) for each receiver
        that got a message. ``pmf (U, E)`` holds the rows' histograms and receives the new ones; ``payload
        (U, E)`` the senders' pmfs, ``delivered[j, i]`` whether i got j's message. Draw for draw and bit for
        bit the two calls in turn (each receiver's row is independent, so the rows run in parallel threads
        when :func:`parallel_rows`); returns bool (U,): which receivers got anything."""
        U, E = self.U, self.n_bins
        payload = _read_only(np.ascontiguousarray(payload, dtype=np.float32))
        delivered = _read_only(np.ascontiguousarray(delivered, dtype=np.bool_))
        if payload.shape != (U, E) or delivered.shape != (U, U):
            raise ValueError(f"payload: need ({U}, {E}), got {payload.shape}; delivered: need ({U}, {U}), "
                             f"got {delivered.shape}")
        return self._post_fusion(JOINT if joint else FOLD, pmf, payload, delivered)[1]

    def _post_fusion(self, mode, pmf, payload, delivered) -> tuple[np.ndarray, np.ndarray]:
        U, E = self.U, self.n_bins
        if pmf.shape != (U, E) or pmf.dtype != np.float64 or not pmf.flags.c_contiguous or not pmf.flags.writeable:
            raise ValueError(f"pmf: need a writeable C-contiguous float64 ({U}, {E}) array (the rows' histograms)")
        X = self.scratch
        (fuse_rows_par if self._parallel() else fuse_rows)(self.gens, mode, self.arrays, self.net.arrays, pmf,
                                                            payload, delivered, X)
        _, _, _, _, moved, ok, got = self._scratch_arrays
        self.restart_collapsed(pmf, ok)
        return moved.copy(), got.copy()

    def restart_collapsed(self, pmf: np.ndarray, ok: np.ndarray) -> None:
        """Restart the rows with nothing left after eq. 28's scaling (``ok`` False) from the uniform prior,
        counting each in ``collapses``; ``pmf`` gets their new histograms."""
        if not ok.all():
            for i in np.flatnonzero(~ok):
                self.collapses[i] += 1
                self.uniform_prior(int(i))
                pmf[i] = self.histogram_one(int(i))


def _read_only(a: np.ndarray) -> np.ndarray:
    if not a.flags.writeable:
        return a
    v = a.view()
    v.flags.writeable = False  # the engine's messages are read-only: one kernel signature for every caller
    return v


_NO_PAYLOAD = _read_only(np.zeros((0, 0), dtype=np.float32))  # what the kernels' GIVEN mode gets for messages
_NO_DELIVERY = _read_only(np.zeros((0, 0), dtype=np.bool_))


def compile_kernels(net: RoadNetwork, parallel: bool | None = None) -> None:
    """Compile (or load from numba's cache) the filter kernels on a two-particle bank over ``net``;
    draws nothing from any generator the caller owns. ``parallel``: the row-parallel variants too (None: when
    this process may use more than one thread now, the only case in which :func:`parallel_rows` picks them;
    they take about a quarter of the filters' cold compile, which a one-thread sweep or test worker skips)."""
    if parallel is None:
        parallel = numba.get_num_threads() > 1
    variants = (False, True) if parallel else (False,)
    bank = ParticleBank(net, 1, 2, max_speed_mps=1.0, refresh_prob=0.5, rng=np.random.default_rng(0))
    one = np.ones(1)
    lk = (np.full(1, 0.9), np.full(1, 0.1))
    for par in variants:
        bank.frame(0.1, lk, np.zeros((1, 2)), np.zeros(1), one, one, parallel=par)
        bank.frame(0.1, parallel=par)
    bank.predict(0.1)
    bank.observe(lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.observe_items(np.zeros(1, dtype=np.int64), lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.resample_if_needed()
    bank.w[:] = [[1.0, 0.0]]
    bank.resample_if_needed()
    own = bank.histogram_one(0)
    B = bank.n_bins
    bank.apply_pmf(0, np.full(B, 1.0 / B), own, np.empty(B))
    bank.apply_pmfs(np.full((1, B), 1.0 / B), np.ones(1, dtype=bool), bank.histogram())
    # a two-UAV bank: the reweighting kernels, rows one after another (and in parallel threads with
    # ``parallel``), and the Hellinger rules' comms tick with read-only messages as the engine passes them
    two = ParticleBank(net, 2, 2, max_speed_mps=1.0, rng=np.random.default_rng(0))
    for par in variants:
        two.parallel = par
        two.apply_pmfs(np.full((2, B), 1.0 / B), np.ones(2, dtype=bool), two.histogram())
        two.fuse_inboxes(two.histogram(), two.histogram(), ~np.eye(2, dtype=bool))
