"""Particle filters over the road graph: one per UAV, batched in arrays ``[U, N]`` (paper §2.1, §3.2).

State of particle k of UAV i (the paper's θ = {e, p, v}, with p in metres instead of [0, 1]):
``edge[i, k]`` (int32), ``s[i, k]`` metres along the edge's polyline, ``v[i, k]`` m/s, and a
normalised weight ``w[i, k]``.

Motion model (the target's own model): ``s += v dt``; at an edge's end the particle carries its
overshoot onto a successor drawn uniformly (``succ[succ_ptr[e] + floor(u deg[e])]``), as the target
chooses at junctions; the speed follows a random walk ``v += N(0, σ² dt)`` reflected into
``[0, v_max]``. A particle also *re-appears* uniformly anywhere on the network with probability
``refresh_prob`` per frame (a mixture motion model). Without it, many frames of z = 0 plus resampling
can leave no particle where the target really is, and the filter would never find it again.

Correction (eq. 3): ``w ← w p(z | x)`` with the camera likelihood of :mod:`cosim.agents.camera`, then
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
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from cosim.belief.fusion import _fold_row, _joint_row, _sqrt_senders
from cosim.world.buildings import sight_clear
from cosim.world.network import RoadNetwork

_EMPTY = np.zeros(0)


def _per_uav(x, U: int) -> np.ndarray:
    """A float64 ``(U,)`` array from a scalar or an array of U values."""
    a = np.asarray(x, dtype=np.float64)
    return a if a.shape == (U,) else np.full(U, float(a))



@numba.njit(cache=True, inline="always")
def _uniform_point(gen, cum_len, length):  # pragma: no cover
    """One point uniform over the network's length: (edge, s). One ``random()`` draw."""
    g = gen.random() * cum_len[-1]
    e = np.searchsorted(cum_len, g, side="right")
    if e > cum_len.shape[0] - 1:
        e = cum_len.shape[0] - 1
    ss = g - (cum_len[e] - length[e])
    return e, min(max(ss, 0.0), length[e])


@numba.njit(cache=True)
def _prior_row(gen, i, edge, s, v, w, vmax, cum_len, length):  # pragma: no cover
    """Row i to the uniform prior: ``random(N)`` positions, then ``random(N)`` speeds, weights 1/N."""
    N = edge.shape[1]
    for k in range(N):
        e, ss = _uniform_point(gen, cum_len, length)
        edge[i, k] = e
        s[i, k] = ss
    for k in range(N):
        v[i, k] = gen.random() * vmax
    for k in range(N):
        w[i, k] = 1.0 / N


@numba.njit(cache=True)
def _predict_row(gen, i, edge, s, v, who, dt, vmax, sigma_sqrt_dt, refresh_p, length, cum_len, succ_ptr, succ,
                 deg):  # pragma: no cover
    """Road-graph motion of row i in place (see :meth:`ParticleBank.predict` for the draws).

    ``who`` is scratch of N int64: first the particles past their edge's end, then the ones that re-appear.
    """
    N = edge.shape[1]
    m = 0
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
        u = gen.random()
        while ss > length[e]:
            ss -= length[e]
            d = deg[e]
            x = u * d
            j = int(x)
            if j >= d:
                j = d - 1
            u = x - j  # the remainder is again uniform and independent of j: the next junction's
            e = succ[succ_ptr[e] + j]
        edge[i, k] = e
        s[i, k] = ss
    if refresh_p > 0.0:  # i.i.d. Bernoulli(p) per particle, by geometric gaps between the chosen ones
        m = 0
        k = -1
        while True:
            k += gen.geometric(refresh_p)
            if k >= N:
                break
            who[m] = k
            m += 1
        for r in range(m):
            e, ss = _uniform_point(gen, cum_len, length)
            edge[i, who[r]] = e
            s[i, who[r]] = ss
        for r in range(m):
            v[i, who[r]] = gen.random() * vmax


@numba.njit(cache=True)
def _observe_row(i, edge, s, w, near, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, cx, cy, cos_yaw,
                 sin_yaw, half_along, half_across, lk_in, lk_out, sight_on, sh, sx0, sy0, sinv, hidden,
                 cz):  # pragma: no cover
    """Multiply row i's weights by the camera likelihood in place; returns their new sum.

    Only particles on edges whose lookup-table box comes within the footprint's circumradius of its
    centre are located (``near``, scratch of E booleans); the others are outside for certain. With
    ``sight_on`` (camera occlusion) a particle in the footprint counts as inside only when its edge is not
    in a tunnel (``hidden``) and the ray to the camera at height ``cz`` clears the buildings (``sh``...).
    """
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
            f = s[i, k] * lut_inv_step[e]
            j = int(f)
            if j > lut_last[e]:
                j = lut_last[e]
            if j < 0:
                j = 0
            t = f - j
            if t < 0.0:
                t = 0.0
            elif t > 1.0:
                t = 1.0
            q = lut_ptr[e] + j
            x = lut_x[q] + t * (lut_x[q + 1] - lut_x[q])
            y = lut_y[q] + t * (lut_y[q + 1] - lut_y[q])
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
def _observe(edge, s, w, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, cx, cy, cos_yaw, sin_yaw,
             half_along, half_across, lk_in, lk_out, sight_on, sh, sx0, sy0, sinv, hidden, cz):  # pragma: no cover
    """Multiply every row's weights by its camera likelihood in place; returns the new weight sums."""
    U = edge.shape[0]
    tot = np.zeros(U)
    near = np.empty(bbox.shape[0], dtype=np.bool_)
    for i in range(U):
        tot[i] = _observe_row(i, edge, s, w, near, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, cx[i], cy[i],
                              cos_yaw[i], sin_yaw[i], half_along[i], half_across[i], lk_in[i], lk_out[i], sight_on,
                              sh, sx0, sy0, sinv, hidden, cz[i])
    return tot


@numba.njit(cache=True)
def _observe_items(rows, edge, s, w, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, cx, cy, cos_yaw, sin_yaw,
                   half_along, half_across, lk_in, lk_out, sight_on, sh, sx0, sy0, sinv, hidden,
                   cz):  # pragma: no cover
    """Item k: multiply row ``rows[k]``'s weights by one camera frame's likelihood (footprint k) and
    normalise the row; returns which items left the row with weight (False: every weight vanished)."""
    N = edge.shape[1]
    near = np.empty(bbox.shape[0], dtype=np.bool_)
    ok = np.ones(rows.shape[0], dtype=np.bool_)
    for k in range(rows.shape[0]):
        i = rows[k]
        tot = _observe_row(i, edge, s, w, near, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, cx[k], cy[k],
                           cos_yaw[k], sin_yaw[k], half_along[k], half_across[k], lk_in[k], lk_out[k], sight_on, sh,
                           sx0, sy0, sinv, hidden, cz[k])
        if tot > 0.0 and np.isfinite(tot):
            for q in range(N):
                w[i, q] = w[i, q] / tot
        else:
            ok[k] = False
    return ok


@numba.njit(cache=True)
def _systematic_row(i, u0, w, edge, s, v, idx, e2, s2, v2):  # pragma: no cover
    """Systematic resampling of row i in place: particle k copies the first j whose cumulative weight
    reaches (u0 + k) / N (a merge walk, equal to searchsorted on the cumsum)."""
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


@numba.njit(cache=True)
def _systematic(rows, u0, w, edge, s, v):  # pragma: no cover
    """Systematic resampling of the given rows in place (weights reset to 1/N)."""
    N = w.shape[1]
    idx = np.empty(N, dtype=np.int64)
    e2 = np.empty(N, dtype=edge.dtype)
    s2 = np.empty(N)
    v2 = np.empty(N)
    for r in range(rows.shape[0]):
        _systematic_row(rows[r], u0[r], w, edge, s, v, idx, e2, s2, v2)


@numba.njit(cache=True)
def _scale_to_pmf(i, edge, w, fused, hist, own):  # pragma: no cover
    """Scale row i's weights so each edge's particles sum to ``fused[e]`` (edges with no particle get
    nothing), renormalise, and write the row's edge histogram into ``hist``. False if nothing is left.

    ``own`` is the row's current histogram, or empty to count it here."""
    N = edge.shape[1]
    E = fused.shape[0]
    if own.shape[0] == E:
        for e in range(E):
            hist[e] = own[e]
    else:
        for e in range(E):
            hist[e] = 0.0
        for k in range(N):
            hist[edge[i, k]] += w[i, k]
    for e in range(E):
        hist[e] = fused[e] / hist[e] if hist[e] > 0 else 0.0  # the ratio, per edge
    tot = 0.0
    for k in range(N):
        ww = w[i, k] * hist[edge[i, k]]
        w[i, k] = ww
        tot += ww
    if not (tot > 0.0 and np.isfinite(tot)):
        return False
    for e in range(E):
        hist[e] = 0.0
    for k in range(N):
        ww = w[i, k] / tot
        w[i, k] = ww
        hist[edge[i, k]] += ww
    return True


@numba.njit(cache=True)
def _kth_smallest(x, k):  # pragma: no cover
    """The k-th smallest value of ``x`` (0-based; ``np.partition(x, k)[k]``). For small k one pass with a
    bounded max-heap of the k + 1 smallest values seen (most values are rejected by one comparison), else
    ``np.partition``."""
    if k >= 64:
        return np.partition(x, k)[k]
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
def _relocation(i, edge, w, own, fused, victims, new_e):  # pragma: no cover
    """Which of row i's particles :meth:`ParticleBank.apply_pmf` moves, and to which edges.

    Fills ``victims[:moved]`` and ``new_e[:moved]`` and returns ``moved``. Victims are the particles
    with the lowest weight after eq. 28, ties to the lower index, in index order; the first particle
    of each occupied edge is never one of them. Draws nothing: :func:`_relocate_row` moves them.
    """
    N = edge.shape[1]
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
                e = edge[i, k]
                if first[e] < 0:  # never empty an edge the fused pmf keeps: its first particle stays
                    first[e] = k
                    post[k] = np.inf
                else:
                    pk = w[i, k] * fused[e] / (own[e] if own[e] > 0 else 1.0)
                    post[k] = pk
                    if pk < np.inf:
                        n_free += 1
            moved = min(moved, n_free)
        if moved:
            thr = _kth_smallest(post, moved - 1)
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


#: teams at least this large share one sum per inbox in ``hellinger_joint`` and ``geometric`` (smaller ones:
#: the plain per-receiver loops are faster; the two differ by rounding, so the threshold is part of a result)
SHARED_SUMS_MIN_UAVS = 8


@numba.njit(cache=True)
def _relocate_row(gen, i, edge, s, v, w, pmf, fused, victims, new_e, length, vmax):  # pragma: no cover
    """:func:`_relocation` for row i, then the moves themselves: each victim goes to its new edge with weight
    1, then ``random()`` per victim for its place along the edge, then ``random()`` per victim for its speed
    (the draws of ``gen.random(m) * length``, ``gen.random(m) * vmax``). Returns the number moved."""
    m = _relocation(i, edge, w, pmf, fused, victims, new_e)
    for r in range(m):
        edge[i, victims[r]] = new_e[r]
        w[i, victims[r]] = 1.0
    for r in range(m):
        s[i, victims[r]] = gen.random() * length[new_e[r]]
    for r in range(m):
        v[i, victims[r]] = gen.random() * vmax
    return m


#: what :func:`_fuse_row` does before eq. 28: the sequential fold, the joint barycentre, or nothing (the fused
#: pmfs are given, :meth:`ParticleBank.apply_pmfs`)
FOLD, JOINT, GIVEN = 0, 1, 2


@numba.njit(cache=True)
def _fuse_row(gen, i, mode, edge, s, v, w, pmf, sqrt_payload, delivered, fused, acc, victims, new_e, moved, ok, got,
              length, vmax):  # pragma: no cover
    """Row i's part of a comms tick: its fused pmf (mode FOLD: the sequential fold, JOINT: the joint
    barycentre, into ``fused[i]``; GIVEN: ``fused[i]`` as it is, for the rows with ``got[i]``), then eq. 28
    with the relocation (:func:`_relocate_row`, drawing from ``gen``) and the scaling (:func:`_scale_to_pmf`,
    the new histogram into ``pmf[i]``). Reads ``pmf`` only in row i, so rows may run in any order."""
    if mode == FOLD:
        got[i] = _fold_row(i, pmf, sqrt_payload, delivered, fused)
    elif mode == JOINT:
        got[i] = _joint_row(i, pmf, sqrt_payload, delivered, fused, acc)
    moved[i] = 0
    if got[i]:
        moved[i] = _relocate_row(gen, i, edge, s, v, w, pmf[i], fused[i], victims[i], new_e[i], length, vmax)
        ok[i] = _scale_to_pmf(i, edge, w, fused[i], pmf[i], pmf[i] if moved[i] == 0 else np.zeros(0))


@numba.njit(cache=True)
def _fuse_rows(gens, mode, edge, s, v, w, pmf, payload, sqrt_payload, delivered, fused, victims, new_e, moved, ok,
               got, length, vmax):  # pragma: no cover
    """:func:`_fuse_row` for every row, one after another, after the senders' square roots (FOLD, JOINT)."""
    if mode != GIVEN:
        _sqrt_senders(payload, delivered, sqrt_payload)
    acc = np.empty(pmf.shape[1])
    for i in range(edge.shape[0]):
        _fuse_row(gens[i], i, mode, edge, s, v, w, pmf, sqrt_payload, delivered, fused, acc, victims, new_e, moved,
                  ok, got, length, vmax)


@numba.njit(cache=True, parallel=True)
def _fuse_rows_par(gens, mode, edge, s, v, w, pmf, payload, sqrt_payload, delivered, fused, victims, new_e, moved,
                   ok, got, length, vmax):  # pragma: no cover
    """:func:`_fuse_rows` with rows in parallel threads: row i reads the shared square roots and its own row,
    writes only its own slices and draws only from ``gens[i]``, so the result is the same for any thread
    count."""
    if mode != GIVEN:
        _sqrt_senders(payload, delivered, sqrt_payload)
    for q in numba.prange(edge.shape[0]):
        i = np.int64(q)
        acc = np.empty(pmf.shape[1])
        _fuse_row(gens[i], i, mode, edge, s, v, w, pmf, sqrt_payload, delivered, fused, acc, victims, new_e, moved,
                  ok, got, length, vmax)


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
def _sum_sq(w):  # pragma: no cover
    out = np.zeros(w.shape[0])
    for i in range(w.shape[0]):
        acc = 0.0
        for k in range(w.shape[1]):
            acc += w[i, k] * w[i, k]
        out[i] = acc
    return out


@numba.njit(cache=True)
def _predict(gens, edge, s, v, who, dt, vmax, sigma_sqrt_dt, refresh_p, length, cum_len, succ_ptr, succ,
             deg):  # pragma: no cover
    for i in range(edge.shape[0]):
        _predict_row(gens[i], i, edge, s, v, who, dt, vmax, sigma_sqrt_dt, refresh_p, length, cum_len, succ_ptr,
                     succ, deg)


@numba.njit(cache=True)
def _frame_row(gen, i, edge, s, v, w, hist, resamples, collapses, dt, vmax, sigma_sqrt_dt, refresh_p, threshold,
               length, cum_len, succ_ptr, succ, deg, observe, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, xy,
               yaw, half_along, half_across, lk_in, lk_out, prior_cum, prior_len, sight_on, sh, sx0, sy0, sinv, hidden,
               cz):  # pragma: no cover
    """One camera frame of row i, drawing only from ``gen`` (the row's generator) and touching only row
    i's slices: predict, correct, resample when due, histogram (see :meth:`ParticleBank.frame`)."""
    N = edge.shape[1]
    who = np.empty(N, dtype=np.int64)
    _predict_row(gen, i, edge, s, v, who, dt, vmax, sigma_sqrt_dt, refresh_p, length, cum_len, succ_ptr, succ, deg)
    done = False
    if observe:
        near = np.empty(bbox.shape[0], dtype=np.bool_)
        tot = _observe_row(i, edge, s, w, near, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, xy[i, 0],
                           xy[i, 1], math.cos(yaw[i]), math.sin(yaw[i]), half_along[i], half_across[i], lk_in[i],
                           lk_out[i], sight_on, sh, sx0, sy0, sinv, hidden, cz[i])
        if tot > 0.0 and np.isfinite(tot):
            for e in range(hist.shape[1]):
                hist[i, e] = 0.0
            sq = 0.0
            for k in range(N):
                ww = w[i, k] / tot
                w[i, k] = ww
                sq += ww * ww
                hist[i, edge[i, k]] += ww
            done = True
            if 1.0 / sq < threshold * N:
                _systematic_row(i, gen.random(), w, edge, s, v, who, np.empty(N, dtype=edge.dtype), np.empty(N),
                                np.empty(N))
                resamples[i] += 1
                done = False
        else:  # every weight vanished: start afresh, uniform (the likelihood was of the old positions)
            _prior_row(gen, i, edge, s, v, w, vmax, prior_cum, prior_len)
            collapses[i] += 1
    if not done:
        for e in range(hist.shape[1]):
            hist[i, e] = 0.0
        for k in range(N):
            hist[i, edge[i, k]] += w[i, k]


@numba.njit(cache=True)
def _frame(gens, edge, s, v, w, hist, resamples, collapses, dt, vmax, sigma_sqrt_dt, refresh_p, threshold, length,
           cum_len, succ_ptr, succ, deg, observe, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, xy, yaw,
           half_along, half_across, lk_in, lk_out, prior_cum, prior_len, sight_on, sh, sx0, sy0, sinv, hidden,
           cz):  # pragma: no cover
    """One camera frame of every filter, row after row (:func:`_frame_row` with row i's generator)."""
    for i in range(edge.shape[0]):
        _frame_row(gens[i], i, edge, s, v, w, hist, resamples, collapses, dt, vmax, sigma_sqrt_dt, refresh_p,
                   threshold, length, cum_len, succ_ptr, succ, deg, observe, bbox, lut_ptr, lut_inv_step, lut_last,
                   lut_x, lut_y, xy, yaw, half_along, half_across, lk_in, lk_out, prior_cum, prior_len, sight_on, sh,
                   sx0, sy0, sinv, hidden, cz)


@numba.njit(cache=True, parallel=True)
def _frame_par(gens, edge, s, v, w, hist, resamples, collapses, dt, vmax, sigma_sqrt_dt, refresh_p, threshold,
               length, cum_len, succ_ptr, succ, deg, observe, bbox, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, xy,
               yaw, half_along, half_across, lk_in, lk_out, prior_cum, prior_len, sight_on, sh, sx0, sy0, sinv, hidden,
               cz):  # pragma: no cover
    """:func:`_frame` with rows in parallel threads: row i draws only from its own generator and writes only
    its own slices, so the result is the same for any thread count and any order of the rows."""
    for q in numba.prange(edge.shape[0]):
        i = np.int64(q)
        _frame_row(gens[i], i, edge, s, v, w, hist, resamples, collapses, dt, vmax, sigma_sqrt_dt, refresh_p,
                   threshold, length, cum_len, succ_ptr, succ, deg, observe, bbox, lut_ptr, lut_inv_step, lut_last,
                   lut_x, lut_y, xy, yaw, half_along, half_across, lk_in, lk_out, prior_cum, prior_len, sight_on, sh,
                   sx0, sy0, sinv, hidden, cz)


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
    """

    def __init__(self, net: RoadNetwork, n_uavs: int, n_particles: int, *, max_speed_mps: float,
                 speed_noise_mps: float = 1.0, refresh_prob: float = 0.0, resample_threshold: float = 0.5,
                 rng: np.random.Generator | Sequence[np.random.Generator]):
        self.net = net
        self.U = int(n_uavs)
        self.N = int(n_particles)
        self.vmax = float(max_speed_mps)
        self.sigma = float(speed_noise_mps)
        self.refresh_prob = float(refresh_prob)
        self.resample_threshold = float(resample_threshold)
        self.rngs = _row_generators(rng, self.U)
        self._gens = numba.typed.List(self.rngs)  # what the kernels take (cheaper to pass than a Generator)
        self._cum_len = np.cumsum(net.length)
        # the prior (and a collapsed filter's restart) covers the search area; refresh the whole network
        self._prior_len = np.ascontiguousarray(net.area_length, dtype=np.float64)
        self._prior_cum = np.cumsum(self._prior_len)
        self._succ_ptr = net.succ_ptr
        self._succ = net.succ
        self._deg = net.out_degree
        self.edge = np.empty((self.U, self.N), dtype=np.int32)
        self.s = np.empty((self.U, self.N))
        self.v = np.empty((self.U, self.N))
        self.w = np.full((self.U, self.N), 1.0 / self.N)
        self.resamples = np.zeros(self.U, dtype=np.int64)
        self.collapses = np.zeros(self.U, dtype=np.int64)
        self._who = np.empty(self.N, dtype=np.int64)  # scratch of the kernels (particle indices of a row)
        self._victims = self._new_e = None  # scratch of the kernels after fusion, allocated on first use
        self._fuse_scratch = None  # (the senders' square roots, the fused pmfs)
        self.set_sight(None)
        self.uniform_prior()

    def set_sight(self, grid=None, hidden: np.ndarray | None = None, default_z_m: float = 0.0) -> None:
        """Camera occlusion (``camera.occlusion``): ``grid`` a :class:`cosim.world.buildings.HeightGrid`,
        ``hidden`` bool (E,) edges in tunnels; a particle in a footprint then counts as inside only if the
        camera sees it. ``default_z_m``: the camera height of frames that carry none. None: no occlusion."""
        if grid is None:
            self._sight = (False, np.zeros((1, 1), dtype=np.float32), 0.0, 0.0, 1.0, np.zeros(self.net.n_edges, bool))
        else:
            hid = np.zeros(self.net.n_edges, bool) if hidden is None else np.ascontiguousarray(hidden, dtype=np.bool_)
            self._sight = (True, *grid.args(), hid)
        self.sight_default_z = float(default_z_m)

    def _cz(self, z, n: int) -> np.ndarray:
        if z is None:
            return np.full(n, self.sight_default_z)
        return _per_uav(z, n) if np.ndim(z) == 0 else np.ascontiguousarray(z, dtype=np.float64).reshape(n)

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
        """
        _predict(self._gens, self.edge, self.s, self.v, self._who, float(dt), self.vmax, self._sigma_sqrt(dt),
                 self.refresh_prob, self.net.length, self._cum_len, self._succ_ptr, self._succ, self._deg)

    def _sigma_sqrt(self, dt: float) -> float:
        return self.sigma * math.sqrt(dt) if self.sigma > 0 else 0.0

    # ---------------------------------------------------------------- frame
    def frame(self, dt: float, likelihood: tuple[np.ndarray, np.ndarray] | None = None,
              uav_xy: np.ndarray | None = None, yaw: np.ndarray | None = None, half_along=None,
              half_across=None, uav_z=None) -> np.ndarray:
        """One camera frame of every filter in one compiled pass; returns the edge pmfs ``(U, E)``.

        ``likelihood`` is ``(lk_in, lk_out)`` per UAV, the camera model's p(z | inside / outside the
        footprint) for this frame's detections (:func:`cosim.agents.camera.likelihood_factors`).
        Row after row: :meth:`predict` (``dt``), then, when ``likelihood`` is given, the camera correction of
        :meth:`observe` (with its collapse recovery) and systematic resampling when due (one
        ``random()`` for the row), then the row's edge histogram (eq. 6). For one UAV it equals
        ``predict``, ``observe``, ``resample_if_needed`` and ``histogram`` called in turn, draw for
        draw; with several UAVs, too, since each row draws only from its own generator. With more than one
        thread (:func:`parallel_rows`) the rows run in parallel; the result is the same.
        Without ``likelihood`` (camera off) the filters only predict.
        """
        U = self.U
        hist = np.empty((U, self.net.n_edges))
        if likelihood is None:
            zero = np.zeros(U)
            xy, yaw, ha, hc, lk_in, lk_out = np.zeros((U, 2)), zero, zero, zero, zero, zero
        else:
            xy = np.ascontiguousarray(uav_xy, dtype=np.float64).reshape(U, 2)
            yaw = np.ascontiguousarray(yaw, dtype=np.float64)
            ha, hc = _per_uav(half_along, U), _per_uav(half_across, U)
            lk_in, lk_out = (_per_uav(x, U) for x in likelihood)
        (_frame_par if parallel_rows(U) else _frame)(*self._frame_args(hist, dt, likelihood is not None, xy, yaw, ha,
                                                                         hc, lk_in, lk_out, uav_z))
        return hist

    def _frame_args(self, hist, dt, observe, xy, yaw, ha, hc, lk_in, lk_out, uav_z) -> tuple:
        return (self._gens, self.edge, self.s, self.v, self.w, hist, self.resamples, self.collapses, float(dt),
                self.vmax, self._sigma_sqrt(dt), self.refresh_prob, self.resample_threshold, self.net.length,
                self._cum_len, self._succ_ptr, self._succ, self._deg, observe, self.net.lut_bbox, *self.net.lut, xy,
                yaw, ha, hc, lk_in, lk_out, self._prior_cum, self._prior_len, *self._sight, self._cz(uav_z, self.U))

    # --------------------------------------------------------------- update
    def positions(self) -> np.ndarray:
        """Ground points ``(U, N, 2)`` of all particles."""
        return self.net.positions(self.edge, self.s)

    def observe(self, likelihood: tuple[np.ndarray, np.ndarray], uav_xy: np.ndarray, yaw: np.ndarray,
                half_along: np.ndarray, half_across: np.ndarray, uav_z=None) -> None:
        """Camera correction of every filter in one pass (eq. 3 with eq. 30-33).

        Equivalent to ``update(Cameras.likelihood(z, in_footprint(positions(), ...)))`` without the
        ``(U, N)`` temporaries: a particle inside UAV i's footprint is weighted by ``lk_in[i]``, one
        outside by ``lk_out[i]`` (``likelihood`` = :func:`cosim.agents.camera.likelihood_factors`);
        then weights are renormalised.
        """
        lk_in, lk_out = (_per_uav(x, self.U) for x in likelihood)
        net = self.net
        tot = _observe(self.edge, self.s, self.w, net.lut_bbox, *net.lut,
                       np.ascontiguousarray(uav_xy[:, 0], dtype=np.float64),
                       np.ascontiguousarray(uav_xy[:, 1], dtype=np.float64), np.cos(yaw), np.sin(yaw),
                       np.broadcast_to(np.asarray(half_along, dtype=np.float64), (self.U,)).copy(),
                       np.broadcast_to(np.asarray(half_across, dtype=np.float64), (self.U,)).copy(), lk_in, lk_out,
                       *self._sight, self._cz(uav_z, self.U))
        self._normalise(tot)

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
        if rows.size == 0:
            return rows
        lk_in, lk_out = (np.ascontiguousarray(x, dtype=np.float64) for x in likelihood)
        xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
        yaw = np.ascontiguousarray(yaw, dtype=np.float64)
        net = self.net
        ok = _observe_items(rows, self.edge, self.s, self.w, net.lut_bbox, *net.lut, np.ascontiguousarray(xy[:, 0]),
                            np.ascontiguousarray(xy[:, 1]), np.cos(yaw), np.sin(yaw),
                            np.ascontiguousarray(half_along, dtype=np.float64),
                            np.ascontiguousarray(half_across, dtype=np.float64), lk_in, lk_out, *self._sight,
                            self._cz(z, len(rows)))
        for i in np.unique(rows[~ok]):
            self.collapses[i] += 1
            self.uniform_prior(int(i))
        return np.unique(rows)

    def update(self, likelihood: np.ndarray) -> None:
        """Bayes correction (eq. 3) with ``likelihood (U, N)``; recovers from weight collapse."""
        self.w *= likelihood
        self._normalise(self.w.sum(axis=1))

    def _normalise(self, tot: np.ndarray) -> None:
        """Divide each UAV's weights by their sum ``tot``; a UAV whose weights all vanished restarts."""
        bad = ~(tot > 0) | ~np.isfinite(tot)
        if bad.any():
            for i in np.nonzero(bad)[0]:
                self.collapses[i] += 1
                self.uniform_prior(int(i))  # the likelihood was of the old positions: start afresh, uniform
            tot = np.where(bad, 1.0, tot)
        self.w /= tot[:, None]

    def n_eff(self) -> np.ndarray:
        """1 / Σ w² per UAV (summed in particle order, as :meth:`frame` does)."""
        return 1.0 / _sum_sq(self.w)

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the UAVs whose N_eff < threshold · N; returns which resampled."""
        need = self.n_eff() < self.resample_threshold * self.N
        rows = np.nonzero(need)[0]
        if rows.size == 0:
            return need
        u0 = np.array([self.rngs[i].random() for i in rows])
        _systematic(rows.astype(np.int64), u0, self.w, self.edge, self.s, self.v)
        self.w[rows] = 1.0 / self.N
        self.resamples[rows] += 1
        return need

    # ------------------------------------------------------------ histogram
    def histogram(self) -> np.ndarray:
        """Edge pmfs E_w(i, e) (eq. 6) of all UAVs, ``(U, E)``."""
        E = self.net.n_edges
        flat = self.edge + (np.arange(self.U, dtype=np.int64) * E)[:, None]
        return np.bincount(flat.ravel(), weights=self.w.ravel(), minlength=self.U * E).reshape(self.U, E)

    def histogram_one(self, i: int) -> np.ndarray:
        return np.bincount(self.edge[i], weights=self.w[i], minlength=self.net.n_edges)

    # --------------------------------------------------------------- fusion
    def apply_pmf(self, i: int, fused: np.ndarray, own: np.ndarray | None = None,
                  out: np.ndarray | None = None) -> int:
        """Reweight UAV ``i``'s particles so its edge histogram equals ``fused`` (eq. 28).

        ``w_k ← w_k F(e_k) / E_w(i, e_k)``, with ``own`` = E_w(i, ·), the row's current histogram
        (:meth:`histogram_one` if not given). Mass that ``fused`` puts on edges where UAV i has no
        particle would vanish under eq. 28, so particles are moved there (uniform along the edge):
        the lowest-weight particles are relocated, each new edge getting about ``F(e) N`` of them (at
        least one), and every edge's particles are finally scaled to sum to ``F(e)``. Returns the
        number of particles relocated; the row's new edge histogram is written into ``out`` if given.
        """
        own = np.ascontiguousarray(self.histogram_one(i) if own is None else own, dtype=np.float64)
        fused = np.ascontiguousarray(fused, dtype=np.float64)
        hist = np.empty(self.net.n_edges) if out is None else out
        moved = _relocate_row(self.rngs[i], int(i), self.edge, self.s, self.v, self.w, own, fused, self._who,
                              np.empty(self.N, dtype=self.edge.dtype), self.net.length, self.vmax)
        # scale each edge's particles to sum to fused(e); within an edge the weights keep their ratios
        # (the histogram passed in is the row's when no particle moved)
        if not _scale_to_pmf(i, self.edge, self.w, fused, hist, _EMPTY if moved else own):  # nothing left
            self.collapses[i] += 1
            self.uniform_prior(i)
            hist[:] = self.histogram_one(i)
        return moved

    def apply_pmfs(self, fused: np.ndarray, rows: np.ndarray, pmf: np.ndarray) -> np.ndarray:
        """:meth:`apply_pmf` for every UAV i with ``rows[i]``, in one compiled call (the same draws: each row
        draws only from its own generator); ``pmf (U, E)`` holds the UAVs' current histograms and receives the
        new ones. Returns the number of particles relocated per UAV."""
        fused = np.ascontiguousarray(fused, dtype=np.float64)
        if not fused.flags.writeable:  # one kernel signature whatever the caller passed
            fused = fused.copy()
        got = np.array(rows, dtype=np.bool_).reshape(self.U)
        return self._post_fusion(GIVEN, pmf, _NO_PAYLOAD, _NO_DELIVERY, fused, got)

    def fuse_inboxes(self, pmf: np.ndarray, payload: np.ndarray, delivered: np.ndarray,
                     joint: bool = False) -> np.ndarray:
        """A comms tick of the Hellinger rules in one compiled pass: every receiver's fused pmf
        (:func:`cosim.belief.fusion.fuse_inboxes`: the sequential fold of eq. 27, or with ``joint`` the
        barycentre of its own pmf and all its messages), then eq. 28 (:meth:`apply_pmfs`) for each receiver
        that got a message. ``pmf (U, E)`` holds the rows' histograms and receives the new ones; ``payload
        (U, E)`` the senders' pmfs, ``delivered[j, i]`` whether i got j's message. Draw for draw and bit for
        bit the two calls in turn (each receiver's row is independent, so the rows run in parallel threads
        when :func:`parallel_rows`); returns bool (U,): which receivers got anything."""
        U, E = self.U, self.net.n_edges
        payload = _read_only(np.ascontiguousarray(payload, dtype=np.float32))
        delivered = _read_only(np.ascontiguousarray(delivered, dtype=np.bool_))
        if payload.shape != (U, E) or delivered.shape != (U, U):
            raise ValueError(f"payload: need ({U}, {E}), got {payload.shape}; delivered: need ({U}, {U}), "
                             f"got {delivered.shape}")
        got = np.zeros(U, dtype=np.bool_)
        self._post_fusion(JOINT if joint else FOLD, pmf, payload, delivered, None, got)
        return got

    def _post_fusion(self, mode, pmf, payload, delivered, fused, got) -> np.ndarray:
        U, E = self.U, self.net.n_edges
        if pmf.shape != (U, E) or pmf.dtype != np.float64 or not pmf.flags.c_contiguous or not pmf.flags.writeable:
            raise ValueError(f"pmf: need a writeable C-contiguous float64 ({U}, {E}) array (the rows' histograms)")
        if self._fuse_scratch is None:
            self._fuse_scratch = (np.empty((U, E)), np.empty((U, E)))
            self._victims = np.empty((U, self.N), dtype=np.int64)
            self._new_e = np.empty((U, self.N), dtype=self.edge.dtype)
        sqrt_payload, out = self._fuse_scratch
        if fused is None:
            fused = out
        elif fused.shape != (U, E):
            raise ValueError(f"fused: need ({U}, {E}), got {fused.shape}")
        moved = np.zeros(U, dtype=np.int64)
        ok = np.ones(U, dtype=np.bool_)
        (_fuse_rows_par if parallel_rows(U) else _fuse_rows)(
            self._gens, mode, self.edge, self.s, self.v, self.w, pmf, payload, sqrt_payload, delivered, fused,
            self._victims, self._new_e, moved, ok, got, self.net.length, self.vmax)
        self.restart_collapsed(pmf, ok)
        return moved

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


def compile_kernels(net: RoadNetwork) -> None:
    """Compile (or load from numba's cache) the filter kernels on a two-particle bank over ``net``;
    draws nothing from any generator the caller owns."""
    bank = ParticleBank(net, 1, 2, max_speed_mps=1.0, refresh_prob=0.5, rng=np.random.default_rng(0))
    one = np.ones(1)
    lk = (np.full(1, 0.9), np.full(1, 0.1))
    bank.frame(0.1, lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.frame(0.1)
    for kernel in (_frame, _frame_par):  # both, whatever the thread count now
        kernel(*bank._frame_args(np.empty((1, net.n_edges)), 0.1, True, np.zeros((1, 2)), np.zeros(1), one, one,
                                 *lk, None))
    bank.predict(0.1)
    bank.observe(lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.observe_items(np.zeros(1, dtype=np.int64), lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.resample_if_needed()
    bank.w[:] = [[1.0, 0.0]]
    bank.resample_if_needed()
    own = bank.histogram_one(0)
    bank.apply_pmf(0, np.full(net.n_edges, 1.0 / net.n_edges), own, np.empty(net.n_edges))
    bank.apply_pmfs(np.full((1, net.n_edges), 1.0 / net.n_edges), np.ones(1, dtype=bool), bank.histogram())
    # a two-UAV bank: the row-parallel reweighting kernels when this process runs more than one thread
    two = ParticleBank(net, 2, 2, max_speed_mps=1.0, rng=np.random.default_rng(0))
    two.apply_pmfs(np.full((2, net.n_edges), 1.0 / net.n_edges), np.ones(2, dtype=bool), two.histogram())
    # the Hellinger rules' comms tick, with read-only messages as the engine passes them
    two.fuse_inboxes(two.histogram(), two.histogram(), ~np.eye(2, dtype=bool))
