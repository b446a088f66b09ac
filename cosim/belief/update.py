"""The camera update of the filters (eq. 3 with eq. 30-33): a row's weights times the likelihood of one camera
frame's footprint and reading, inside or outside (with camera occlusion: seen or not)."""

from __future__ import annotations

import math

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.channel import channel_observed
from cosim.world.buildings import sight_clear
from cosim.world.network import lut_point

@numba.njit(cache=True)
def observe_row(i, F, near, net, look, k_look, cos_yaw, sin_yaw):  # pragma: no cover
    """Multiply row i's weights by the likelihood of footprint ``k_look`` of ``look`` (a
    :class:`~cosim.belief.structs.Look`: its centre, half sizes, likelihood factors and camera height; its heading's
    ``cos_yaw``, ``sin_yaw``) in place; returns their new sum. The row's mass inside the footprint before the update
    (C(S), eq. 34) goes to ``look.c_in[k_look]``.

    Only particles on edges whose lookup-table box comes within the footprint's circumradius of its
    centre are located (``near``, scratch of E booleans); the others are outside for certain. With
    camera occlusion (``F.sight_on``) a particle in the footprint counts as inside only when its edge is not
    in a tunnel (``F.hidden``) and the ray to the camera at height ``cz`` clears the buildings.
    """
    q = k_look
    cx, cy, half_along, half_across = look.xy[q, 0], look.xy[q, 1], look.half_along[q], look.half_across[q]
    lk_in, lk_out, cz = look.lk_in[q], look.lk_out[q], look.cz[q]
    edge, s, w, bbox = F.edge, F.s, F.w, net.bbox
    channels = F.lacc.shape[1] > 0  # the channel rule's log factors (cosim.belief.channel)
    log_ratio = math.log(max(lk_in, 1e-300) / max(lk_out, 1e-300)) if channels else 0.0
    sight_on, hidden, sh, sx0, sy0, sinv = F.sight_on, F.hidden, F.sight_h, F.sight_x0, F.sight_y0, F.sight_inv
    N = edge.shape[1]
    r = math.sqrt(half_along * half_along + half_across * half_across) * (1.0 + 1e-9) + 1e-9
    for e in range(bbox.shape[0]):
        gx = max(bbox[e, 0] - cx, 0.0, cx - bbox[e, 2])
        gy = max(bbox[e, 1] - cy, 0.0, cy - bbox[e, 3])
        near[e] = gx * gx + gy * gy <= r * r
    acc = 0.0
    m_in = 0.0  # the weight inside the footprint before the update, and all of it
    m_all = 0.0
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
        w0 = w[i, k]
        m_all += w0
        if inside:
            m_in += w0
            if channels:
                channel_observed(i, k, F, log_ratio)
        ww = w0 * (lk_in if inside else lk_out)
        w[i, k] = ww
        acc += ww
    look.c_in[k_look] = m_in / m_all if m_all > 0.0 else 0.0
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
        tot = observe_row(i, F, near, net, look, k, cos_yaw[k], sin_yaw[k])
        if tot > 0.0 and np.isfinite(tot):
            for q in range(N):
                w[i, q] = w[i, q] / tot
        else:
            ok[k] = False
    return ok
