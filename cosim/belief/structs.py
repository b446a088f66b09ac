"""The filters' kernel structs: a particle bank, a camera frame's footprints and a comms tick's scratch as the
compiled kernels take them (:mod:`cosim.common.structs`), and the pmf cell of a particle (:func:`bin_of`)."""

from __future__ import annotations

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.common.structs import KernelStruct, Proxy, declare

#: the fields of :class:`FilterArrays`, in order
FILTER_FIELDS = ("edge", "s", "v", "w", "resamples", "collapses", "vmax", "refresh_p", "threshold", "prior_cum",
                 "prior_len", "sight_on", "sight_h", "sight_x0", "sight_y0", "sight_inv", "hidden", "bin_on", "bin_ptr",
                 "bin_inv", "bin_last", "bin_edge", "bin_start", "bin_len", "turn_cum", "dest", "nh_next", "nh_cum",
                 "u_edge", "stop_p", "stop_mean", "wait", "tau", "speed_sd", "lacc")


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
    (``nh_next`` of shape (0, 0) and ``dest`` (U, 0): the model is off); the street speeds
    (``filter.speed = "street"``, :mod:`cosim.belief.motion`): each edge's street speed ``u_edge``, the stop
    probability ``stop_p`` and mean wait ``stop_mean`` at its end junction (E,) each, each particle's remaining
    wait ``wait`` (U, N), the speed's relaxation time ``tau`` and spread ``speed_sd`` (a share of the street's
    speed) (``u_edge`` empty and ``wait`` (U, 0): the paper's speeds); and for the ``channel`` fusion rule each
    particle's log factors since the last exchange with each team mate ``lacc`` (U, U, N) (:mod:`cosim.belief.channel`;
    (U, 0, N) without the rule)."""


declare(FilterArraysType, FilterArrays, FILTER_FIELDS)

#: the fields of :class:`Look`, in order: per UAV (or per item), float64
LOOK_FIELDS = ("xy", "yaw", "half_along", "half_across", "lk_in", "lk_out", "cz", "c_in", "tx", "ty", "near_r", "est_x",
               "est_y", "mass_near")


class LookType(KernelStruct):
    pass


class Look(Proxy):
    """One camera frame's footprints and likelihood factors, per UAV: centre ``xy`` (U, 2), ``yaw``, half sizes
    ``half_along``, ``half_across``, ``lk_in`` / ``lk_out`` (:func:`cosim.agents.sensor.likelihood_factors`) and
    the camera heights ``cz`` (for occlusion); and what the update found, ``c_in``: each row's mass inside its
    footprint *before* the update, C(S) of eq. 34 as the filter predicted it (the calibration measure reads it).
    With ``near_r`` > 0 (the track measures) the frame also writes each row's point estimate ``est_x``, ``est_y``
    and its mass within ``near_r`` of the car at ``tx``, ``ty`` (:mod:`cosim.belief.estimate`). A bank owns one
    and fills it per frame."""


declare(LookType, Look, LOOK_FIELDS)

#: the fields of :class:`FuseScratch`, in order
FUSE_FIELDS = ("sqrt_payload", "fused", "victims", "new_e", "moved", "ok", "got", "floor", "ratio")


class FuseScratchType(KernelStruct):
    pass


class FuseScratch(Proxy):
    """A comms tick's working arrays: the senders' square-root pmfs (unused by the ``channel`` rule) and the
    fused pmfs (U, E), the relocation's victims and their new edges (U, N), per receiver the particles moved,
    whether the row kept weight and whether it got anything (U,), and the ``channel`` rule's floor ε π (E,) and its
    senders' news ``ratio`` (U, U, E: sender, receiver, cell; (0, 0, 0) without the rule)."""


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


@numba.njit(cache=True, inline="always")
def row_sums(F, i, cell, given, out):  # pragma: no cover
    """Row i's weight per cell, Σ_{k in e} w_ik, into ``out`` (B floats): ``given`` copied when it holds B floats
    (the row's histogram as a frame summed it: the same additions in the same order), else summed here over the
    particles' cells ``cell`` (:func:`row_cells`)."""
    B = out.shape[0]
    if given.shape[0] == B:
        for e in range(B):
            out[e] = given[e]
        return
    for e in range(B):
        out[e] = 0.0
    w = F.w
    for k in range(w.shape[1]):
        out[cell[k]] += w[i, k]
