"""The camera's target detector (eq. 30-36), as one injected object: :class:`Sensor` and the paper's
:class:`BinarySensor`.

A downward camera reports z in {0, 1} about whether the target is in its footprint S, with a
false-positive rate α and a false-negative rate β (eq. 30-33):

    P(z = 1 | θ ∈ S) = 1 − β,   P(z = 0 | θ ∈ S) = β,
    P(z = 1 | θ ∉ S) = α,       P(z = 0 | θ ∉ S) = 1 − α.

A :class:`Sensor` gives each camera's rates from its state (:meth:`Sensor.rates`: α and β at the cameras'
heights); everything else is derived from them here, once: the likelihood factors (:meth:`Sensor.factors`),
P(z = 1) of a look whose footprint holds mass C (:meth:`Sensor.p_one`), C_opt (eq. 35-36,
:meth:`Sensor.c_opt`), the expected information of a look (:meth:`Sensor.information`) and the z = 0
reweighting of the mass inside a footprint (:meth:`Sensor.miss_ratio`). The trial builds one sensor
(``camera.sensor``: :data:`SENSORS`, default ``"binary"``) and hands it to the cameras' detection draw
(:mod:`cosim.agents.camera`), whose frames carry the filters' likelihood factors (:mod:`cosim.belief`), to the
planners (:class:`cosim.planning.base.PlannerContext` ``sensor``; ``PlanView.c_opt`` at the UAV's height) and to
the information half-life (:mod:`cosim.study.halflife`). The compiled helpers (``*_nb``) are the same formulas
for the kernels, which take per-camera rates. :class:`BinarySensor` has constant rates (the paper's camera); a
sensor of your own subclasses :class:`Sensor`, overrides :meth:`~Sensor.rates` (and may declare ``Settings``,
keys of ``[camera]``), and every component follows it. This module holds the only defaults of α and β (the
paper's lab camera, §5.3).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.common.registry import Registry

#: false-positive rate P(z=1 | target outside the footprint) of the paper's lab camera (§5.3)
DEFAULT_ALPHA = 0.0247
#: false-negative rate P(z=0 | target inside the footprint) of the paper's lab camera (§5.3)
DEFAULT_BETA = 0.2304


def check_rates(alpha: float, beta: float) -> None:
    """α, β in [0, 1) with α + β < 1 (an informative sensor); ValueError otherwise."""
    for name, x in (("alpha", alpha), ("beta", beta)):
        if not (0.0 <= x < 1.0) or not math.isfinite(x):
            raise ValueError(f"{name}={x!r} must lie in [0, 1)")
    if alpha + beta >= 1.0:
        raise ValueError(f"alpha + beta = {alpha + beta!r} must be < 1 (the sensor must be informative)")


# ----------------------------------------------------------------------------------- eq. 30-33
def likelihood_factors(z: np.ndarray, alpha: float, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """The likelihood p(z | x) of eq. 30-33 as two factors per camera: ``(lk_in, lk_out)``.

    ``lk_in[i]`` = p(z_i | target inside camera i's footprint): 1 − β for z = 1, β for z = 0;
    ``lk_out[i]`` = p(z_i | target outside): α for z = 1, 1 − α for z = 0. float64 ``(U,)`` each.
    """
    z1 = np.asarray(z) == 1
    lk_in = np.where(z1, 1.0 - beta, beta).astype(np.float64)
    lk_out = np.where(z1, alpha, 1.0 - alpha).astype(np.float64)
    return lk_in, lk_out


@numba.njit(cache=True, inline="always")
def factors_nb(hit, alpha, beta):  # pragma: no cover
    """:func:`likelihood_factors` of one reading (``hit``: z = 1) in a kernel: ``(lk_in, lk_out)``."""
    if hit:
        return 1.0 - beta, alpha
    return beta, 1.0 - alpha


@numba.njit(cache=True, inline="always")
def detect_nb(gen, inside, alpha, beta):  # pragma: no cover
    """One reading drawn from ``gen`` (one ``random()``): True (z = 1) with probability 1 − β inside the
    footprint, α outside."""
    p1 = 1.0 - beta if inside else alpha
    return gen.random() < p1


# ----------------------------------------------------------------------------- information
def _xlogx(x: float) -> float:
    return 0.0 if x == 0.0 else x * math.log(x)


def c_opt(alpha: float, beta: float) -> float:
    """Footprint probability mass that maximises the sensor's mutual information (eq. 35–36).

    .. math::
        C_{opt} = \\frac{1 - \\alpha(\\gamma + 1)}{(1 - \\alpha - \\beta)(\\gamma + 1)}, \\quad
        \\gamma = \\left[\\frac{\\alpha^\\alpha (1-\\alpha)^{1-\\alpha}}
                               {\\beta^\\beta (1-\\beta)^{1-\\beta}}\\right]^{1/(1-\\alpha-\\beta)}

    0.5 for a symmetric sensor (α = β), ≈ 0.481 for (0.01, 0.05). ValueError if α or β is outside
    [0, 1) or α + β ≥ 1.
    """
    check_rates(alpha, beta)
    log_gamma = ((_xlogx(alpha) + _xlogx(1.0 - alpha)) - (_xlogx(beta) + _xlogx(1.0 - beta))) / (1.0 - alpha - beta)
    g1 = math.exp(log_gamma) + 1.0
    return (1.0 - alpha * g1) / ((1.0 - alpha - beta) * g1)


def binary_entropy(p: np.ndarray) -> np.ndarray:
    """Binary entropy in nats (0 at p ∈ {0, 1})."""
    p = np.asarray(p, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -(p * np.log(p) + (1.0 - p) * np.log1p(-p))
    return np.where((p <= 0.0) | (p >= 1.0), 0.0, out)


def binary_mi(c: float | np.ndarray, alpha: float, beta: float) -> float | np.ndarray:
    """Mutual information (nats) between "target in footprint" x ~ Bernoulli(c) and the reading z.

    I(x; z) = H(z) − H(z | x), with P(z=1) = c(1−β) + (1−c)α and H(z | x) = c·H_b(β) + (1−c)·H_b(α)
    (eq. 30–33); eq. 35 is its maximiser over c. ``c`` is the mass inside the footprint, C(S) of eq. 34.
    """
    check_rates(alpha, beta)
    c = np.asarray(c, dtype=float)
    p1 = c * (1.0 - beta) + (1.0 - c) * alpha
    out = binary_entropy(p1) - (c * binary_entropy(beta) + (1.0 - c) * binary_entropy(alpha))
    return float(out) if out.ndim == 0 else out


@numba.njit(cache=True, inline="always")
def entropy_nb(p):  # pragma: no cover
    """:func:`binary_entropy` of one probability, in a kernel."""
    if p <= 0.0 or p >= 1.0:
        return 0.0
    return -(p * math.log(p) + (1.0 - p) * math.log1p(-p))


@numba.njit(cache=True, inline="always")
def mi_nb(C, alpha, beta, h_alpha, h_beta):  # pragma: no cover
    """:func:`binary_mi` of a footprint mass ``C`` in a kernel, given H_b(α) and H_b(β)."""
    p1 = C * (1.0 - beta) + (1.0 - C) * alpha
    return entropy_nb(p1) - (C * h_beta + (1.0 - C) * h_alpha)


@numba.njit(cache=True, inline="always")
def miss_nb(C, alpha, beta):  # pragma: no cover
    """P(z = 0) of a look whose footprint holds mass ``C``: C β + (1 − C)(1 − α)."""
    return C * beta + (1.0 - C) * (1.0 - alpha)


@numba.njit(cache=True, inline="always")
def true_hit_nb(C, beta):  # pragma: no cover
    """P(z = 1 and the target in the footprint) of a look whose footprint holds mass ``C``: C (1 − β)."""
    return C * (1.0 - beta)


@numba.njit(cache=True, inline="always")
def miss_ratio_nb(alpha, beta):  # pragma: no cover
    """β / (1 − α): the z = 0 likelihood inside a footprint relative to outside (the z = 0 update reweights the
    mass inside by it)."""
    return beta / (1.0 - alpha)


class Sensor:
    """A camera's binary target detector whose rates may depend on the camera's state (module docstring).

    Subclasses override :meth:`rates`; every other method derives from it. ``alpha``, ``beta``: the scenario's
    ``camera.alpha`` and ``camera.beta`` (the rates at the reference state, for a sensor that varies them);
    ``settings``: the sensor's own ``Settings`` (keys of ``[camera]``), or None. Arrays are per camera; a
    scalar height gives scalars.
    """

    #: the sensor's own ``[camera]`` keys, a dataclass validated at load (:mod:`cosim.common.settings`), or None
    Settings: type | None = None
    #: True: :meth:`rates` is the same at every height (the cameras ask once, not at every frame)
    constant: bool = False

    def __init__(self, alpha: float = DEFAULT_ALPHA, beta: float = DEFAULT_BETA, settings: Any = None):
        check_rates(alpha, beta)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.settings = settings

    def rates(self, alt_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(α, β) of cameras at heights ``alt_m`` (m): float64 arrays of its shape, each rate in [0, 1) with
        α + β < 1."""
        raise NotImplementedError

    # ------------------------------------------------------------ derived from the rates
    def rates_at(self, alt_m: float) -> tuple[float, float]:
        """(α, β) of one camera at height ``alt_m``, floats."""
        a, b = self.rates(np.full(1, float(alt_m)))
        return float(a[0]), float(b[0])

    def factors(self, z: np.ndarray, alt_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`likelihood_factors` of readings ``z (U,)`` by cameras at heights ``alt_m (U,)``."""
        a, b = self.rates(np.asarray(alt_m, dtype=np.float64))
        z1 = np.asarray(z) == 1
        return np.where(z1, 1.0 - b, b).astype(np.float64), np.where(z1, a, 1.0 - a).astype(np.float64)

    def p_detect(self, inside: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
        """P(z = 1) for each footprint: 1 − β where the target is inside, α elsewhere."""
        a, b = self.rates(np.asarray(alt_m, dtype=np.float64))
        return np.where(inside, 1.0 - b, a)

    def p_one(self, c, alt_m: float) -> float | np.ndarray:
        """P(z = 1) of a look whose footprint holds mass ``c`` (C(S), eq. 34): c (1 − β) + (1 − c) α."""
        a, b = self.rates_at(alt_m)
        return np.asarray(c) * (1.0 - b) + (1.0 - np.asarray(c)) * a

    def c_opt(self, alt_m: float) -> float:
        """C_opt (eq. 35-36) of a camera at height ``alt_m``."""
        return c_opt(*self.rates_at(alt_m))

    def information(self, c, alt_m: float) -> float | np.ndarray:
        """The expected information (nats) of a look with footprint mass ``c`` (:func:`binary_mi`)."""
        return binary_mi(c, *self.rates_at(alt_m))

    def miss_ratio(self, alt_m: float) -> float:
        """β / (1 − α) at height ``alt_m``: a z = 0 reading's likelihood inside the footprint relative to outside."""
        a, b = self.rates_at(alt_m)
        return b / (1.0 - a)


class BinarySensor(Sensor):
    """The paper's camera: the same α, β at every height (eq. 30-33)."""

    @property
    def constant(self) -> bool:
        """True unless a subclass gives :meth:`rates` of its own (then its rates may vary)."""
        return type(self).rates is BinarySensor.rates

    def __init__(self, alpha: float = DEFAULT_ALPHA, beta: float = DEFAULT_BETA, settings: Any = None):
        super().__init__(alpha, beta, settings)
        self._arrays: tuple[np.ndarray, np.ndarray] | None = None  # rates() of the last shape asked for
        self._c_opt = c_opt(self.alpha, self.beta)

    def rates(self, alt_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shape = np.shape(alt_m)
        cached = self._arrays
        if cached is None or cached[0].shape != shape:
            self._arrays = cached = (np.full(shape, self.alpha), np.full(shape, self.beta))  # (kept: read them only)
        return cached

    def rates_at(self, alt_m: float) -> tuple[float, float]:
        return self.alpha, self.beta

    def c_opt(self, alt_m: float = 0.0) -> float:
        return self._c_opt

    def factors(self, z: np.ndarray, alt_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return likelihood_factors(z, self.alpha, self.beta)

    def p_detect(self, inside: np.ndarray, alt_m: np.ndarray | None = None) -> np.ndarray:
        return np.where(inside, 1.0 - self.beta, self.alpha)

    def mi(self, c: float | np.ndarray) -> float | np.ndarray:
        """:func:`binary_mi` of footprint mass ``c``."""
        return binary_mi(c, self.alpha, self.beta)

    def __repr__(self) -> str:
        return f"BinarySensor(alpha={self.alpha!r}, beta={self.beta!r})"

    def __eq__(self, other) -> bool:
        return type(other) is BinarySensor and (other.alpha, other.beta) == (self.alpha, self.beta)

    def __hash__(self) -> int:
        return hash((self.alpha, self.beta))


def _check_sensor(obj) -> None:
    if not (isinstance(obj, type) and issubclass(obj, Sensor)) and not callable(obj):
        raise TypeError("expected a Sensor subclass (or a callable taking alpha, beta, settings)")


#: sensors by name (``camera.sensor``)
SENSORS: Registry[type[Sensor]] = Registry("sensor", "camera.sensor", _check_sensor)
SENSORS.register("binary", BinarySensor)


def make_sensor(spec: str = "binary", alpha: float = DEFAULT_ALPHA, beta: float = DEFAULT_BETA, settings: Any = None,
                *, base_dir: str | None = None, file: str | None = None) -> Sensor:
    """The sensor ``spec`` names (a registered name or ``"module:attr"``) with the camera's rates and its settings."""
    sensor = SENSORS.resolve(spec, base_dir=base_dir, file=file)(alpha, beta, settings)
    if not isinstance(sensor, Sensor):
        from cosim.common.errors import UserError

        raise UserError(f"{spec!r} built a {type(sensor).__name__}, not a Sensor", file=file, key="camera.sensor")
    return sensor
