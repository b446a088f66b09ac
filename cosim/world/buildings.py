"""Buildings of a city (``NAME.buildings.npz``, written by ``cosim import-osm``): footprints, heights, tunnels,
and the compiled line-of-sight tests the cameras and the obstacle radio use.

Terrain is flat and roads lie at z = 0. The footprints are rasterised once per (file, default height)
into a height grid of ``CELL_M`` (1 m) cells over the network's box (a cell holds the tallest building
whose footprint contains its centre; 0 elsewhere). A ray is marched over the grid in half-cell steps:

- :func:`sight_clear` — from a ground point to a camera: blocked where a cell is taller than the ray
  at that point (the ground point's own half-cell is skipped: a road lies beside its facades);
- :func:`crossing` — between two UAVs: the walls it crosses (entries into and exits from cells under
  a roof taller than the line) and the metres it runs below roofs, for the radio's obstacle term.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source

CELL_M = 1.0
#: height of a building without ``height`` or ``building:levels`` (scenario ``network.building_height_m``)
DEFAULT_HEIGHT_M = 10.0


def buildings_path(net_path: str | Path) -> Path:
    """``NAME.buildings.npz`` beside ``NAME.net.xml``."""
    p = Path(net_path)
    stem = p.name[: -len(".net.xml")] if p.name.endswith(".net.xml") else p.stem
    return p.with_name(stem + ".buildings.npz")


@dataclass(frozen=True)
class HeightGrid:
    """Building heights on a regular grid: ``h[iy, ix]`` metres over cell (x0 + ix·cell, y0 + iy·cell)."""

    h: np.ndarray  # float32 (ny, nx)
    x0: float
    y0: float
    cell: float

    @property
    def inv_cell(self) -> float:
        return 1.0 / self.cell

    def args(self) -> tuple:
        """What the kernels take: (h, x0, y0, 1 / cell)."""
        return self.h, float(self.x0), float(self.y0), float(self.inv_cell)


@dataclass(frozen=True)
class Buildings:
    """A city's buildings (network metres): polygons, heights (unknown ones filled), tunnel edges."""

    ring_ptr: np.ndarray
    ring_xy: np.ndarray
    poly_ptr: np.ndarray
    height: np.ndarray
    tunnel_edges: tuple[str, ...]
    path: Path | None = None

    @property
    def n(self) -> int:
        return len(self.height)

    def rings(self, b: int) -> list[np.ndarray]:
        """The rings of building ``b``: its outline, then its holes (open, ``(n, 2)``)."""
        return [self.ring_xy[self.ring_ptr[r]:self.ring_ptr[r + 1]] for r in range(self.poly_ptr[b], self.poly_ptr[b + 1])]

    def hidden_edges(self, net) -> np.ndarray:
        """bool (E,): the network's edges in tunnels (never seen by a camera)."""
        idx = net.index
        out = np.zeros(net.n_edges, dtype=bool)
        for e in self.tunnel_edges:
            if e in idx:
                out[idx[e]] = True
        return out

    def grid(self, bbox: tuple[float, float, float, float], cell: float = CELL_M) -> HeightGrid:
        """Rasterise the footprints over ``bbox`` (x0, y0, x1, y1)."""
        from shapely import Polygon, contains_xy

        x0, y0, x1, y1 = bbox
        x0, y0 = math.floor(x0 - 2 * cell), math.floor(y0 - 2 * cell)
        nx = int(math.ceil((x1 + 2 * cell - x0) / cell))
        ny = int(math.ceil((y1 + 2 * cell - y0) / cell))
        h = np.zeros((ny, nx), dtype=np.float32)
        for b in range(self.n):
            rs = self.rings(b)
            poly = Polygon(rs[0], holes=rs[1:])
            bx0, by0, bx1, by1 = poly.bounds
            i0, i1 = max(int((bx0 - x0) / cell), 0), min(int((bx1 - x0) / cell) + 1, nx)
            j0, j1 = max(int((by0 - y0) / cell), 0), min(int((by1 - y0) / cell) + 1, ny)
            if i0 >= i1 or j0 >= j1:
                continue
            cx = x0 + (np.arange(i0, i1) + 0.5) * cell
            cy = y0 + (np.arange(j0, j1) + 0.5) * cell
            X, Y = np.meshgrid(cx, cy)
            inside = contains_xy(poly, X, Y)
            block = h[j0:j1, i0:i1]
            np.maximum(block, np.where(inside, np.float32(self.height[b]), np.float32(0.0)), out=block)
        return HeightGrid(h, float(x0), float(y0), float(cell))


def load_buildings(path: str | Path, default_height_m: float = DEFAULT_HEIGHT_M) -> Buildings:
    """Read a buildings file; unknown heights become ``default_height_m``."""
    from cosim.common.errors import UserError

    p = Path(path)
    if not p.is_file():
        raise UserError("no such buildings file", file=str(p), key="network.buildings")
    try:
        with np.load(p, allow_pickle=False) as z:
            h = np.asarray(z["height"], dtype=np.float64).copy()
            h[~np.isfinite(h)] = float(default_height_m)
            return Buildings(np.asarray(z["ring_ptr"]), np.asarray(z["ring_xy"], dtype=np.float64),
                             np.asarray(z["poly_ptr"]), h, tuple(str(e) for e in z["tunnel_edges"]), p)
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"not a buildings file (cosim import-osm writes NAME.buildings.npz): {exc}", file=str(p),
                        key="network.buildings") from None


@lru_cache(maxsize=8)
def _grid_cached(path: str, mtime: float, default_height_m: float, bbox: tuple, cell: float):
    b = load_buildings(path, default_height_m)
    return b, b.grid(bbox, cell)


def buildings_and_grid(path: str | Path, default_height_m: float, bbox, cell: float = CELL_M):
    """(Buildings, HeightGrid) for a file, cached per process (sweeps rasterise a city once per worker)."""
    p = Path(path)
    return _grid_cached(str(p.resolve()), p.stat().st_mtime, float(default_height_m), tuple(map(float, bbox)), cell)


def write_box_buildings(path: str | Path, boxes: list[tuple[float, float, float, float, float]],
                        tunnel_edges: tuple[str, ...] = ()) -> Path:
    """A buildings file of axis-aligned boxes ``(x0, y0, x1, y1, height)`` (hand-made nets and tests)."""
    rings = [np.array([[a, b], [c, b], [c, d], [a, d]], dtype=np.float64) for a, b, c, d, _ in boxes]
    ptr = np.concatenate([[0], np.cumsum([len(r) for r in rings])]).astype(np.int64)
    p = Path(path)
    np.savez_compressed(p, ring_ptr=ptr, ring_xy=np.concatenate(rings) if rings else np.zeros((0, 2)),
                        poly_ptr=np.arange(len(rings) + 1, dtype=np.int64),
                        height=np.array([h for *_, h in boxes], dtype=np.float64),
                        is_part=np.zeros(len(rings), dtype=bool), osm_id=np.arange(len(rings), dtype=np.int64),
                        tunnel_edges=np.asarray(list(tunnel_edges), dtype=str))
    return p


# ------------------------------------------------------------------------------------- kernels
@numba.njit(cache=True)
def sight_clear(px, py, cx, cy, cz, h, x0, y0, inv_cell):  # pragma: no cover
    """Whether the ray from ground point (px, py, 0) to the camera at (cx, cy, cz) clears every building."""
    dx = cx - px
    dy = cy - py
    n = int(math.hypot(dx, dy) * inv_cell * 2.0) + 1  # half-cell steps
    ny, nx = h.shape
    for k in range(1, n + 1):
        t = k / n
        ix = int((px + t * dx - x0) * inv_cell)
        iy = int((py + t * dy - y0) * inv_cell)
        if 0 <= ix < nx and 0 <= iy < ny and h[iy, ix] > t * cz:
            return False
    return True


@numba.njit(cache=True)
def crossing(ax, ay, az, bx, by, bz, h, x0, y0, inv_cell):  # pragma: no cover
    """(walls crossed, metres below roofs) of the segment from (ax, ay, az) to (bx, by, bz)."""
    dx = bx - ax
    dy = by - ay
    L = math.hypot(dx, dy)
    n = int(L * inv_cell * 2.0) + 1
    ny, nx = h.shape
    walls = 0
    inside_steps = 0
    was = False
    for k in range(n + 1):
        t = k / n
        ix = int((ax + t * dx - x0) * inv_cell)
        iy = int((ay + t * dy - y0) * inv_cell)
        z = az + t * (bz - az)
        now = 0 <= ix < nx and 0 <= iy < ny and h[iy, ix] > z
        if now != was and k > 0:
            walls += 1
        if now:
            inside_steps += 1
        was = now
    if was:
        walls += 1  # the end lies under a roof: its wall counts too (a UAV never does: they fly above)
    d3 = math.sqrt(L * L + (bz - az) * (bz - az))
    return walls, inside_steps * d3 / n if n > 0 else 0.0


@numba.njit(cache=True)
def visible_mask(px, py, cam_x, cam_y, cam_z, h, x0, y0, inv_cell):  # pragma: no cover
    """bool (K,): which ground points are visible from the one camera."""
    out = np.empty(px.shape[0], dtype=np.bool_)
    for k in range(px.shape[0]):
        out[k] = sight_clear(px[k], py[k], cam_x, cam_y, cam_z, h, x0, y0, inv_cell)
    return out


@numba.njit(cache=True)
def visible_road(cx, cy, cz, cos_yaw, sin_yaw, half_along, half_across, hidden, net, grid):  # pragma: no cover
    """(visible, total) metres of road in one footprint: the lookup table's samples inside it, each worth
    its sample spacing, and those of them a camera at (cx, cy, cz) sees (not in a tunnel, ray clear);
    ``net`` is the :class:`~cosim.world.network.NetArrays`, ``grid`` the height grid's (h, x0, y0, inv_cell)
    (:meth:`HeightGrid.args`)."""
    h, x0, y0, inv_cell = grid
    bbox, lut_ptr, lut_last, lut_inv_step, lut_x, lut_y = net.bbox, net.lut_ptr, net.lut_last, net.lut_inv_step, \
        net.lut_x, net.lut_y
    r = math.sqrt(half_along * half_along + half_across * half_across) + 1e-9
    vis = 0.0
    tot = 0.0
    for e in range(bbox.shape[0]):
        gx = max(bbox[e, 0] - cx, 0.0, cx - bbox[e, 2])
        gy = max(bbox[e, 1] - cy, 0.0, cy - bbox[e, 3])
        if gx * gx + gy * gy > r * r:
            continue
        step = 1.0 / lut_inv_step[e]
        for q in range(lut_ptr[e], lut_ptr[e] + lut_last[e] + 1):
            dx = lut_x[q] - cx
            dy = lut_y[q] - cy
            if abs(dx * cos_yaw + dy * sin_yaw) <= half_along and abs(-dx * sin_yaw + dy * cos_yaw) <= half_across:
                tot += step
                if not hidden[e] and sight_clear(lut_x[q], lut_y[q], cx, cy, cz, h, x0, y0, inv_cell):
                    vis += step
    return vis, tot


def compile_kernels(net) -> None:
    """Compile (or load from numba's cache) the line-of-sight kernels (``net``: a RoadNetwork, for
    :func:`visible_road`)."""
    h = np.zeros((2, 2), dtype=np.float32)
    sight_clear(0.0, 0.0, 1.0, 1.0, 10.0, h, 0.0, 0.0, 1.0)
    crossing(0.0, 0.0, 10.0, 1.0, 1.0, 10.0, h, 0.0, 0.0, 1.0)
    visible_mask(np.zeros(1), np.zeros(1), 1.0, 1.0, 10.0, h, 0.0, 0.0, 1.0)
    visible_road(0.0, 0.0, 10.0, 1.0, 0.0, 1.0, 1.0, np.zeros(net.n_edges, np.bool_), net.arrays, (h, 0.0, 0.0, 1.0))
