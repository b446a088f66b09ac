"""The filters' row loops: one camera frame of a row (predict, correct, resample when due, histogram: eq. 3-6) and a
comms tick of a row (its fused pmf, then eq. 28 with the relocation), each drawing only from its UAV's generator and
touching only its row, and their loops over the rows (one after another, or in parallel threads: the same result).
The belief worker (:mod:`cosim.belief.worker`) runs :func:`frame_row` and :func:`fuse_row` itself."""

from __future__ import annotations

import math

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.channel import channel_after, channel_out, channel_row
from cosim.belief.estimate import estimate_row
from cosim.belief.fusion import fold_row, joint_row, sqrt_senders
from cosim.belief.motion import predict_row, prior_row
from cosim.belief.relocate import relocate_row, scale_to_pmf
from cosim.belief.resample import systematic_row
from cosim.belief.structs import row_cells
from cosim.belief.update import observe_row

#: what :func:`fuse_row` does before eq. 28: the sequential fold, the joint barycentre, nothing (the fused
#: pmfs are given, :meth:`ParticleBank.apply_pmfs`), or the channel filter (:mod:`cosim.belief.channel`)
FOLD, JOINT, GIVEN, CHANNEL = 0, 1, 2, 3


@numba.njit(cache=True)
def fuse_row(gen, i, mode, F, net, pmf, delivered, X, acc):  # pragma: no cover
    """Row i's part of a comms tick: its fused pmf (mode FOLD: the sequential fold, JOINT: the joint
    barycentre, into ``X.fused[i]``; GIVEN: ``X.fused[i]`` as it is, for the rows with ``X.got[i]``), then
    eq. 28 with the relocation (:func:`relocate_row`, drawing from ``gen``) and the scaling
    (:func:`scale_to_pmf`, the new histogram into ``pmf[i]``). Reads ``pmf`` only in row i, so rows may run
    in any order; ``acc`` is scratch of E floats."""
    fused, got, moved, ok = X.fused, X.got, X.moved, X.ok
    cells = np.empty(F.edge.shape[1], dtype=F.edge.dtype)
    if mode == FOLD:
        got[i] = fold_row(i, pmf, X.sqrt_payload, delivered, fused)
    elif mode == JOINT:
        got[i] = joint_row(i, pmf, X.sqrt_payload, delivered, fused, acc)
    elif mode == CHANNEL:  # (X.ratio holds the senders' news, channel_out)
        got[i] = channel_row(i, pmf, X.ratio, delivered, fused, X.floor)
    moved[i] = 0
    ok[i] = True
    if got[i]:
        w_before = F.w[i].copy() if mode == CHANNEL else F.w[i, :0]
        cell = row_cells(F, i, cells)
        moved[i] = relocate_row(gen, i, F, pmf[i], fused[i], X.victims[i], X.new_e[i], cell)
        ok[i] = scale_to_pmf(i, F, fused[i], pmf[i], pmf[i] if moved[i] == 0 else np.zeros(0), cell)
        if mode == CHANNEL:
            channel_after(i, F, delivered, w_before)


@numba.njit(cache=True)
def senders_pmfs(mode, F, payload, delivered, X):  # pragma: no cover
    """What the rows of a comms tick read of the senders: their pmfs' square roots into ``X.sqrt_payload`` (FOLD,
    JOINT), each sender's news for each team mate into ``X.ratio`` (CHANNEL, :func:`channel_out`), nothing
    (GIVEN). Before any row fuses: the senders as they were when they sent."""
    if mode == FOLD or mode == JOINT:
        sqrt_senders(payload, delivered, X.sqrt_payload)
    elif mode == CHANNEL:
        B = payload.shape[1]
        cells = np.empty(F.edge.shape[1], dtype=F.edge.dtype)
        c, cw = np.empty(B), np.empty(B)
        for j in range(payload.shape[0]):
            channel_out(j, F, X.ratio, row_cells(F, j, cells), c, cw, c[:0])


@numba.njit(cache=True)
def fuse_rows(gens, mode, F, net, pmf, payload, delivered, X):  # pragma: no cover
    """:func:`fuse_row` for every row, one after another, after the senders' square roots (FOLD, JOINT; CHANNEL:
    their news, :func:`senders_pmfs`)."""
    senders_pmfs(mode, F, payload, delivered, X)
    acc = np.empty(pmf.shape[1])
    for i in range(F.edge.shape[0]):
        fuse_row(gens[i], i, mode, F, net, pmf, delivered, X, acc)


@numba.njit(cache=True, parallel=True)
def fuse_rows_par(gens, mode, F, net, pmf, payload, delivered, X):  # pragma: no cover
    """:func:`fuse_rows` with rows in parallel threads: row i reads the shared square roots and its own row,
    writes only its own slices and draws only from ``gens[i]``, so the result is the same for any thread
    count."""
    senders_pmfs(mode, F, payload, delivered, X)
    for q in numba.prange(F.edge.shape[0]):
        i = np.int64(q)
        acc = np.empty(pmf.shape[1])
        fuse_row(gens[i], i, mode, F, net, pmf, delivered, X, acc)


#: teams at least this large run their rows in parallel threads (the camera frame, the fold, eq. 28's
#: reweighting and the relocation), when there is more than one thread; every row kernel gives the same
#: result on any thread count
PARALLEL_MIN_UAVS = 2


def parallel_rows(U: int) -> bool:
    """Whether a team of ``U`` runs the row-parallel kernels: more than one row, and more than one thread."""
    return U >= PARALLEL_MIN_UAVS and numba.get_num_threads() > 1



@numba.njit(cache=True)
def predict(gens, F, who, dt, sigma_sqrt_dt, net):  # pragma: no cover
    for i in range(F.edge.shape[0]):
        predict_row(gens[i], i, F, who, dt, sigma_sqrt_dt, net)


@numba.njit(cache=True)
def frame_row(gen, i, F, hist, net, look, dt, sigma_sqrt_dt, observe):  # pragma: no cover
    """One camera frame of row i, drawing only from ``gen`` (the row's generator) and touching only row
    i's slices: predict, correct, resample when due, histogram (see :meth:`ParticleBank.frame`)."""
    edge, s, w, threshold = F.edge, F.s, F.w, F.threshold
    N = edge.shape[1]
    who = np.empty(N, dtype=np.int64)
    cells = np.empty(N, dtype=edge.dtype)
    predict_row(gen, i, F, who, dt, sigma_sqrt_dt, net)
    done = False
    if observe:
        near = np.empty(net.bbox.shape[0], dtype=np.bool_)
        tot = observe_row(i, F, near, net, look, i, math.cos(look.yaw[i]), math.sin(look.yaw[i]))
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
    if look.near_r[i] > 0.0:  # the track measures: where the belief says the car is (cosim.belief.estimate)
        estimate_row(i, F, hist, net, look, cells)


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
