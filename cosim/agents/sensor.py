"""The binary sensor of the paper (eq. 30-36): one place for the camera's likelihood, its information and C_opt.

A downward camera reports z in {0, 1} about whether the target is in its footprint S, with a
false-positive rate α and a false-negative rate β (eq. 30-33):

    P(z = 1 | θ ∈ S) = 1 − β,   P(z = 0 | θ ∈ S) = β,
    P(z = 1 | θ ∉ S) = α,       P(z = 0 | θ ∉ S) = 1 − α.

Everything that uses this model reads it here: the cameras' detection draw (:mod:`cosim.agents.camera`),
the filters' likelihood factors (:func:`likelihood_factors`, applied in :mod:`cosim.belief.particles`), the
paper's planner (C_opt of eq. 35-36, :mod:`cosim.planning.mi`) and the ``eig`` planner (the mutual
information of a look with footprint mass C, and the z = 0 update of a look, :mod:`cosim.planning.eig`).
The compiled helpers (``*_nb``) are the same formulas for the kernels; :class:`BinarySensor` bundles a
sensor's rates, and this module holds the only defaults of α and β (the paper's lab camera, §5.3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source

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


@dataclass(frozen=True)
class BinarySensor:
    """A binary sensor's rates (α false positives, β false negatives) and what follows from them."""

    alpha: float = DEFAULT_ALPHA
    beta: float = DEFAULT_BETA

    def __post_init__(self) -> None:
        check_rates(self.alpha, self.beta)

    @cached_property
    def c_opt(self) -> float:
        """:func:`c_opt` (eq. 35–36)."""
        return c_opt(self.alpha, self.beta)

    @property
    def miss_ratio(self) -> float:
        """β / (1 − α): a z = 0 reading's likelihood inside the footprint relative to outside (the z = 0
        update of a look reweights the mass inside by it)."""
        return self.beta / (1.0 - self.alpha)

    def factors(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`likelihood_factors` of readings ``z (U,)``."""
        return likelihood_factors(z, self.alpha, self.beta)

    def mi(self, c: float | np.ndarray) -> float | np.ndarray:
        """:func:`binary_mi` of footprint mass ``c``."""
        return binary_mi(c, self.alpha, self.beta)

    def p_detect(self, inside: np.ndarray) -> np.ndarray:
        """P(z = 1) for each footprint: 1 − β where the target is inside, α elsewhere."""
        return np.where(inside, 1.0 - self.beta, self.alpha)
