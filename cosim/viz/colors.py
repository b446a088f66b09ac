"""The recordings' colours: one per UAV, the target's and the roads', particle weights and pmfs on a viridis scale,
bearing sectors on a hue wheel, radio link margins; and the particles' deterministic subsample."""

from __future__ import annotations

import numpy as np

# tab10 without its red (the target's colour), one colour per UAV (cycled)
PALETTE = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
], dtype=np.uint8)
TARGET_RGB = (230, 30, 30)
ROAD_RGB = (90, 90, 90)

# viridis anchors; a 256-entry lookup table is interpolated from them
VIRIDIS = np.array([
    [68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
    [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37],
], dtype=np.float64)
N_LEVELS = 32  # pmf colours are quantized to this many levels (small palette, compresses well)
PMF_DECADES = 3.0  # pmf colour scale: log10(p / max p) from -PMF_DECADES (dark) to 0 (bright)


def colour_table(n: int) -> np.ndarray:
    """``uint8[n, 3]`` viridis-like colour table (no matplotlib needed)."""
    x = np.linspace(0.0, 1.0, len(VIRIDIS))
    q = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(q, x, VIRIDIS[:, c]) for c in range(3)], axis=1).round().astype(np.uint8)


LUT256 = colour_table(256)
LUT_PMF = colour_table(N_LEVELS)


def uav_color(i: int) -> np.ndarray:
    """RGB ``uint8[3]`` of UAV ``i``."""
    return PALETTE[i % len(PALETTE)]


def weight_colors(w: np.ndarray) -> np.ndarray:
    """RGB ``uint8[N, 3]`` for particle weights: linear in ``w / max(w)`` (all equal -> one colour)."""
    w = np.asarray(w, dtype=np.float64)
    top = float(np.max(w)) if w.size else 0.0
    v = w / top if top > 0 and np.isfinite(top) else np.ones_like(w)
    idx = np.clip(np.nan_to_num(v, nan=0.0) * 255.0, 0, 255).astype(np.intp)
    return LUT256[idx]


#: the eight bearing sectors of :func:`heading_colors`, from east counter-clockwise (E, NE, N, NW, W, SW, S, SE):
#: a hue wheel, so neighbouring sectors have neighbouring hues
HEADING_SECTORS = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")
HEADING_RGB = np.array([[230, 60, 60], [230, 160, 40], [200, 210, 40], [60, 190, 80],
                         [40, 190, 200], [60, 110, 230], [150, 80, 220], [220, 70, 170]], dtype=np.uint8)


def heading_sector(bearing: np.ndarray) -> np.ndarray:
    """The sector index (0..7, :data:`HEADING_SECTORS`) of bearings in radians (counter-clockwise from east)."""
    b = np.mod(np.asarray(bearing, dtype=np.float64), 2 * np.pi)
    return (np.floor(b / (np.pi / 4) + 0.5).astype(np.intp)) % 8


def heading_colors(bearing: np.ndarray) -> np.ndarray:
    """RGB ``uint8[N, 3]`` for bearings in radians: the colour of each one's sector (:func:`heading_sector`)."""
    return HEADING_RGB[heading_sector(bearing)]


def pmf_colors(pmf: np.ndarray) -> np.ndarray:
    """RGBA ``uint8[E, 4]`` for an edge pmf: log scale over ``PMF_DECADES`` below the top edge.

    Edges below that range are drawn faint (alpha 40) so the high-mass part of the belief stands out.
    """
    p = np.nan_to_num(np.asarray(pmf, dtype=np.float64), nan=0.0)
    top = float(p.max()) if p.size else 0.0
    out = np.empty((p.size, 4), dtype=np.uint8)
    if top <= 0:
        out[:, :3] = LUT_PMF[0]
        out[:, 3] = 40
        return out
    with np.errstate(divide="ignore"):
        v = 1.0 + np.log10(np.maximum(p / top, 1e-300)) / PMF_DECADES
    level = np.clip(np.floor(v * (N_LEVELS - 1) + 0.5), 0, N_LEVELS - 1).astype(np.intp)
    out[:, :3] = LUT_PMF[level]
    out[:, 3] = np.where(v > 0, 255, 40).astype(np.uint8)
    return out


def margin_colors(margin_db: np.ndarray) -> np.ndarray:
    """RGB uint8 per link from its margin over the radio threshold: red at 0 dB, yellow at 15, green at 30+."""
    f = np.clip(np.asarray(margin_db, dtype=float) / 30.0, 0.0, 1.0)[:, None]
    red, yellow, green = np.array([220, 40, 40.0]), np.array([230, 200, 30.0]), np.array([40, 170, 60.0])
    c = np.where(f < 0.5, red + (yellow - red) * (2 * f), yellow + (green - yellow) * (2 * f - 1))
    return c.astype(np.uint8)


def subsample_indices(n: int, k: int) -> np.ndarray:
    """``k`` evenly strided indices of ``range(n)`` (all of them when ``n <= k``); deterministic."""
    if n <= k:
        return np.arange(n, dtype=np.intp)
    return (np.arange(k, dtype=np.int64) * n // k).astype(np.intp)
