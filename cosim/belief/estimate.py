"""What a filter's belief says about where the car is, for the track measures (docs/method.md, "Search and track"): the
belief's point estimate and its mass near the car, computed in the frame kernel after the update (so the
belief worker computes them too, with no extra hand-off).

The estimate is a point on the road: on the belief's mode cell (the edge, or with ``comms.bins_m`` the sub-edge
bin, of highest mass), at the weighted mean distance along it of the particles in that cell. (The weighted mean
of every particle's position would fall between streets when the belief is split; the mode cell's point is
where a UAV that trusts its belief would look.) The mass near the car: the weight of the particles within
``r`` metres (straight line) of it.
"""

from __future__ import annotations

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.structs import row_cells
from cosim.world.network import lut_point


@numba.njit(cache=True)
def estimate_row(i, F, hist, net, look, cells):  # pragma: no cover
    """Row i's point estimate into ``look.est_x[i]``, ``look.est_y[i]`` and its mass within ``look.near_r[i]`` of
    (``look.tx[i]``, ``look.ty[i]``) into ``look.mass_near[i]`` (module docstring); ``hist`` holds the row's pmf
    over the cells, ``cells`` is scratch of N int32."""
    edge, s, w, bbox = F.edge, F.s, F.w, net.bbox
    B = hist.shape[1]
    best, top = 0, -1.0
    for b in range(B):
        if hist[i, b] > top:
            top = hist[i, b]
            best = b
    tx, ty, r = look.tx[i], look.ty[i], look.near_r[i]
    cell = row_cells(F, i, cells)
    ws, wsum, mass, e_best = 0.0, 0.0, 0.0, -1
    for k in range(edge.shape[1]):
        e = edge[i, k]
        wk = w[i, k]
        if cell[k] == best:
            ws += wk * s[i, k]
            wsum += wk
            e_best = e
        gx = max(bbox[e, 0] - tx, 0.0, tx - bbox[e, 2])
        gy = max(bbox[e, 1] - ty, 0.0, ty - bbox[e, 3])
        if gx * gx + gy * gy <= r * r:
            x, y = lut_point(net, e, s[i, k])
            if (x - tx) * (x - tx) + (y - ty) * (y - ty) <= r * r:
                mass += wk
    if e_best >= 0 and wsum > 0.0:
        look.est_x[i], look.est_y[i] = lut_point(net, e_best, ws / wsum)
    else:
        look.est_x[i], look.est_y[i] = np.nan, np.nan
    look.mass_near[i] = mass
