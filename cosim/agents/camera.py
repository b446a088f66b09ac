"""Downward cameras: ground footprints and Bernoulli detections with false positives and negatives.

Footprint: a rectangle centred below the UAV, rotated by its yaw (the heading of flight). Its size
along the heading comes from the vertical field of view, across the heading from the horizontal one:
``along = 2 h tan(fov_v / 2)``, ``across = 2 h tan(fov_h / 2)``. At the lab grid's 20 m and the
default ``fov_deg = [64, 50]`` it is 25.0 m across by 18.7 m along, a little under a 30 m block; at
the city scenarios' 40 m, 50.0 x 37.3 m. The footprint size decides every result.

Detector (eq. 30-33): α is the false-positive rate, β the false-negative rate:
``P(z=1 | target in footprint) = 1 - β`` and ``P(z=1 | target outside) = α``. The detector is a
:class:`~cosim.agents.sensor.Sensor` (the trial's ``camera.sensor``; the paper's constant-rate
:class:`~cosim.agents.sensor.BinarySensor` by default), the one place its likelihood, information and C_opt are
written and α and β have defaults (re-exported here as :data:`DEFAULT_ALPHA`, :data:`DEFAULT_BETA`): each frame
asks it for every camera's rates at its height and draws and weighs the readings with them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.agents.sensor import (DEFAULT_ALPHA, DEFAULT_BETA, BinarySensor, Sensor, detect_nb, factors_nb,
                                 likelihood_factors)
from cosim.common.arrays import frozen as _frozen

__all__ = ["DEFAULT_ALPHA", "DEFAULT_BETA", "Cameras", "CameraFrame", "likelihood_factors", "footprint_half_sizes",
           "footprint_corners", "in_footprint", "footprints_contain", "compile_kernels"]


@dataclass(frozen=True)
class CameraFrame:
    """One camera frame of the whole team: detections and footprints (read-only arrays)."""

    t: float  #: simulated time, s
    z: np.ndarray  #: int8 (U,) detections
    xy: np.ndarray  #: (U, 2) footprint centres, network metres
    yaw: np.ndarray  #: (U,) footprint orientation (heading), rad
    half_along: np.ndarray  #: (U,) half size along the heading, m
    half_across: np.ndarray  #: (U,) half size across the heading, m
    lk_in: np.ndarray  #: (U,) p(z | target inside the footprint) (:func:`likelihood_factors`)
    lk_out: np.ndarray  #: (U,) p(z | target outside)
    alt: np.ndarray | None = None  #: (U,) camera heights, m (for camera occlusion)


def footprint_half_sizes(altitude_m: np.ndarray | float, fov_deg: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes (along heading, across heading) of the ground footprint, metres."""
    h = np.asarray(altitude_m, dtype=float)
    along = h * math.tan(math.radians(fov_deg[1]) / 2.0)
    across = h * math.tan(math.radians(fov_deg[0]) / 2.0)
    return along, across


def footprint_corners(xy: np.ndarray, yaw: np.ndarray, altitude_m: np.ndarray,
                      fov_deg: tuple[float, float]) -> np.ndarray:
    """Corners ``(U, 4, 2)`` of the footprints of UAVs at ``xy (U, 2)`` with ``yaw (U,)``."""
    along, across = footprint_half_sizes(altitude_m, fov_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    fwd = np.stack([c, s], axis=-1) * np.asarray(along)[..., None]
    left = np.stack([-s, c], axis=-1) * np.asarray(across)[..., None]
    return np.stack([xy + fwd + left, xy - fwd + left, xy - fwd - left, xy + fwd - left], axis=-2)


def in_footprint(points: np.ndarray, xy: np.ndarray, yaw: np.ndarray, altitude_m: np.ndarray,
                 fov_deg: tuple[float, float]) -> np.ndarray:
    """Whether ground points fall inside each UAV's footprint.

    Parameters
    ----------
    points : ``(U, N, 2)`` (each UAV's own points, e.g. its particles) or ``(U, 2)`` (one point each).
    xy, yaw, altitude_m : ``(U, 2)``, ``(U,)``, ``(U,)``.

    Returns
    -------
    bool array ``(U, N)`` or ``(U,)``.
    """
    along, across = footprint_half_sizes(altitude_m, fov_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    if points.ndim == 3:
        dx = points[..., 0] - xy[:, None, 0]
        dy = points[..., 1] - xy[:, None, 1]
        c, s = c[:, None], s[:, None]
        along, across = np.asarray(along)[:, None], np.asarray(across)[:, None]
    else:
        dx = points[:, 0] - xy[:, 0]
        dy = points[:, 1] - xy[:, 1]
    u = dx * c + dy * s
    v = -dx * s + dy * c
    return (np.abs(u) <= along) & (np.abs(v) <= across)


@numba.njit(cache=True)
def _in_rect(x, y, cx, cy, yaw, along, across):  # pragma: no cover
    """Whether (x, y) lies in the footprint centred at (cx, cy) with heading ``yaw`` and these half sizes."""
    dx = x - cx
    dy = y - cy
    c = math.cos(yaw)
    s = math.sin(yaw)
    return abs(dx * c + dy * s) <= along and abs(-dx * s + dy * c) <= across


@numba.njit(cache=True)
def _contain(x, y, xyz, yaw, along, across):  # pragma: no cover
    U = xyz.shape[0]
    out = np.empty(U, dtype=np.bool_)
    for i in range(U):
        out[i] = _in_rect(x, y, xyz[i, 0], xyz[i, 1], yaw[i], along[i], across[i])
    return out


def footprints_contain(x: float, y: float, xyz: np.ndarray, yaw: np.ndarray, along: np.ndarray,
                       across: np.ndarray) -> np.ndarray:
    """Whether the ground point (x, y) lies in each UAV's footprint: :func:`in_footprint` for one
    point, with the half sizes of :func:`footprint_half_sizes` given (one compiled call per frame)."""
    U = len(xyz)
    return _contain(float(x), float(y), np.ascontiguousarray(xyz, dtype=np.float64),
                    np.ascontiguousarray(yaw, dtype=np.float64), _per_uav(along, U), _per_uav(across, U))


@numba.njit(cache=True)
def _look(x, y, xyz, yaw, tan_along, tan_across, along, across, inside):  # pragma: no cover
    """:func:`footprint_half_sizes` at each camera's height and :func:`footprints_contain` for (x, y), in one
    pass (the same products and comparisons)."""
    for i in range(xyz.shape[0]):
        along[i] = xyz[i, 2] * tan_along
        across[i] = xyz[i, 2] * tan_across
        inside[i] = _in_rect(x, y, xyz[i, 0], xyz[i, 1], yaw[i], along[i], across[i])


@numba.njit(cache=True)
def _take(x, y, xyz, yaw, gens, enabled, tan, rates, f, zi):  # pragma: no cover
    """A frame without occlusion in one pass: :func:`_look`, then the readings of :func:`_detect` (or, with the
    cameras off, z = 0 without a draw), and the frame's copies of the UAVs' positions, headings and heights.
    ``tan``: the half-size factors (along, across); ``rates`` (2, U): each camera's α, β. The outputs, per
    camera, into two blocks (:meth:`Cameras.take` hands out their views): ``f`` float64 (8U,) holds xy (U, 2),
    yaw, height, half sizes along and across, lk_in, lk_out; ``zi`` int8 (2U,) the readings z and whether the
    target is inside. (Ten arguments: an argument costs the loop's thread more to pass than the frame costs
    to compute.)"""
    U = xyz.shape[0]
    xy = f[:2 * U].reshape((U, 2))
    yaw_out, alt, along, across = f[2 * U:3 * U], f[3 * U:4 * U], f[4 * U:5 * U], f[5 * U:6 * U]
    lk_in, lk_out = f[6 * U:7 * U], f[7 * U:8 * U]
    z, inside = zi[:U], zi[U:].view(np.bool_)
    alpha, beta = rates[0], rates[1]
    _look(x, y, xyz, yaw, tan[0], tan[1], along, across, inside)
    if enabled:
        _detect(gens, inside, alpha, beta, z, lk_in, lk_out)
    else:
        for i in range(U):
            z[i] = 0
            lk_in[i], lk_out[i] = factors_nb(False, alpha[i], beta[i])
    for i in range(U):
        xy[i, 0] = xyz[i, 0]
        xy[i, 1] = xyz[i, 1]
        yaw_out[i] = yaw[i]
        alt[i] = xyz[i, 2]


@numba.njit(cache=True)
def _detect(gens, inside, alpha, beta, z, lk_in, lk_out):  # pragma: no cover
    """:meth:`Cameras.observe` then :meth:`Cameras.factors`: one ``random()`` per camera from ``gens[0]``, in
    camera order (the draws of ``rng.random(U)``), camera i with the rates ``alpha[i]``, ``beta[i]``."""
    gen = gens[0]
    for i in range(inside.shape[0]):
        hit = detect_nb(gen, inside[i], alpha[i], beta[i])
        z[i] = 1 if hit else 0
        lk_in[i], lk_out[i] = factors_nb(hit, alpha[i], beta[i])


def _per_uav(x, U: int) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=np.float64)
    return a if a.shape == (U,) else np.full(U, float(a))


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the run loop's camera kernels."""
    cams = Cameras(0.1, 0.1, (60.0, 50.0), np.random.default_rng(0))
    cams.detect(cams.look(0.0, 0.0, np.zeros((1, 3)), np.zeros(1))[2], np.zeros(1))
    for on in (True, False):
        cams.take(0.0, 0.0, 0.0, 0, np.zeros((1, 3)), np.zeros(1), enabled=on)


class Cameras:
    """The team's cameras: one Bernoulli draw per UAV per frame from the trial's camera generator, with the rates the
    detector (``sensor``, default :class:`~cosim.agents.sensor.BinarySensor` of ``alpha``, ``beta``) gives each
    camera at its height."""

    def __init__(self, alpha: float, beta: float, fov_deg: tuple[float, float], rng: np.random.Generator, *,
                 sensor: Sensor | None = None):
        self.sensor = BinarySensor(float(alpha), float(beta)) if sensor is None else sensor
        self.alpha = self.sensor.alpha
        self.beta = self.sensor.beta
        self.fov_deg = (float(fov_deg[0]), float(fov_deg[1]))
        self.rng = rng
        self._gens = None  # the generator as the kernels take it (a typed list), made on first use
        # the factors of footprint_half_sizes: half size = height * tan(half field of view)
        self._tan = (math.tan(math.radians(self.fov_deg[1]) / 2.0), math.tan(math.radians(self.fov_deg[0]) / 2.0))
        self._tan_arr = np.array(self._tan)
        self._rates: np.ndarray | None = None  # a constant sensor's rates (2, U), kept from the first frame
        self._constant = bool(self.sensor.constant)  # (asked once: the frame is the loop's hot path)

    def look(self, x: float, y: float, xyz: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The footprints at a frame and whether the ground point (x, y) is in each: ``(half_along, half_across,
        inside)``, (U,) each, as :func:`footprint_half_sizes` at the cameras' heights ``xyz[:, 2]`` and
        :func:`footprints_contain` give them, in one compiled pass."""
        xyz = np.ascontiguousarray(xyz, dtype=np.float64)
        U = xyz.shape[0]
        along, across, inside = np.empty(U), np.empty(U), np.empty(U, dtype=np.bool_)
        _look(float(x), float(y), xyz, np.ascontiguousarray(yaw, dtype=np.float64), self._tan[0], self._tan[1], along,
              across, inside)
        return along, across, inside

    def take(self, t: float, x: float, y: float, edge: int, xyz: np.ndarray, yaw: np.ndarray, *, enabled: bool = True,
             occlusion=None) -> tuple[CameraFrame, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """The team's camera frame at time ``t``, the target at (x, y) on ``edge`` and the UAVs at ``xyz`` with
        headings ``yaw``: ``(frame, inside, seen)``. ``inside`` (U,): the target in each footprint (and, with
        ``occlusion``, :class:`cosim.agents.occlusion.Occlusion`, seen by its camera); ``seen``: the visible and
        total road under each footprint (occlusion; else None). Disabled cameras read z = 0 without drawing.
        Without occlusion, one compiled call."""
        if occlusion is not None or not (xyz.flags.c_contiguous and xyz.dtype == np.float64):
            along, across, inside = self.look(x, y, xyz, yaw)
            seen = None if occlusion is None else occlusion.apply(x, y, edge, inside, xyz, yaw, along, across)
            alt = xyz[:, 2].copy()
            if enabled:
                z, lk_in, lk_out = self.detect(inside, alt)
            else:
                z = np.zeros(len(xyz), dtype=np.int8)
                lk_in, lk_out = self.factors(z, alt)
            xy, yaw_c = xyz[:, :2].copy(), yaw.copy()
        else:
            if self._gens is None:
                self._gens = numba.typed.List([self.rng])
            U = xyz.shape[0]
            rates = self._rates
            if rates is None or rates.shape[1] != U or not self._constant:
                rates = np.stack(self.sensor.rates(xyz[:, 2])).astype(np.float64)
                if self._constant:
                    self._rates = rates
            f, zi = np.empty(8 * U), np.empty(2 * U, dtype=np.int8)
            _take(float(x), float(y), xyz, np.ascontiguousarray(yaw, dtype=np.float64), self._gens, bool(enabled),
                  self._tan_arr, rates, f, zi)
            xy, yaw_c, alt, along, across = f[:2 * U].reshape(U, 2), f[2 * U:3 * U], f[3 * U:4 * U], f[4 * U:5 * U], \
                f[5 * U:6 * U]
            lk_in, lk_out, z, inside = f[6 * U:7 * U], f[7 * U:], zi[:U], zi[U:].view(np.bool_)
            seen = None
        fr = CameraFrame(t, _frozen(z), _frozen(xy), _frozen(yaw_c), _frozen(along), _frozen(across), _frozen(lk_in),
                         _frozen(lk_out), _frozen(alt))
        return fr, inside, seen

    def _alt(self, alt_m, U: int) -> np.ndarray:
        return np.zeros(U) if alt_m is None else np.ascontiguousarray(alt_m, dtype=np.float64).reshape(U)

    def detect(self, target_inside: np.ndarray, alt_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray,
                                                                                           np.ndarray]:
        """:meth:`observe` then :meth:`factors` in one compiled pass, draw for draw: ``(z, lk_in, lk_out)``;
        ``alt_m``: the cameras' heights (None: 0 m, which only a height-dependent sensor tells apart)."""
        if self._gens is None:
            self._gens = numba.typed.List([self.rng])
        inside = np.ascontiguousarray(target_inside, dtype=np.bool_)
        U = inside.shape[0]
        alpha, beta = self.sensor.rates(self._alt(alt_m, U))
        z, lk_in, lk_out = np.empty(U, dtype=np.int8), np.empty(U), np.empty(U)
        _detect(self._gens, inside, np.ascontiguousarray(alpha, dtype=np.float64),
                np.ascontiguousarray(beta, dtype=np.float64), z, lk_in, lk_out)
        return z, lk_in, lk_out

    def observe(self, target_inside: np.ndarray, alt_m: np.ndarray | None = None) -> np.ndarray:
        """Detections ``z (U,)`` in {0, 1} given whether the target is inside each footprint (eq. 30-33)."""
        inside = np.asarray(target_inside)
        p1 = self.sensor.p_detect(inside, self._alt(alt_m, inside.shape[0]))
        return (self.rng.random(inside.shape[0]) < p1).astype(np.int8)

    def factors(self, z: np.ndarray, alt_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The likelihood factors of this camera's detections ``z (U,)`` (:meth:`Sensor.factors`)."""
        z = np.asarray(z)
        return self.sensor.factors(z, self._alt(alt_m, z.shape[0]))

    def likelihood(self, z: np.ndarray, inside: np.ndarray, alt_m: np.ndarray | None = None) -> np.ndarray:
        """``p(z | particle)`` for particles ``inside (U, N)`` the footprints, given detections ``z (U,)``."""
        lk_in, lk_out = self.factors(z, alt_m)
        return np.where(inside, lk_in[:, None], lk_out[:, None])
