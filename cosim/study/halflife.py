"""The information half-life of a look: how long a street a UAV has seen stays empty of target mass.

A UAV that looks at a street and sees nothing (z = 0) leaves a hole in the posterior: the street's mass drops
to about β of its share. The target's motion refills it. How fast decides how long a teammate can rely on
a shared "I saw nothing there": once the hole has filled, sharing the look is worth nothing. This module
measures it in the posterior of the target's own motion model (the filters' model without refresh: the
*true* posterior of one look, with no other observation), per map and target speed:

1. ``probes`` streets (an edge of the search area drawn in proportion to length, with its reverse edge if the
   street is two-way: one look covers both directions), one filter row each, every row from the uniform prior
   over the search area with ``particles`` particles;
2. the look: each row's weights times the sensor's z = 0 likelihood, β on its street and (1 − α) elsewhere (eq. 3
   with z = 0; the sensor's rates at the camera's height), normalised;
3. predict ``dt`` at a time (random turns, speed random walk, ``refresh_prob = 0``; no resampling: the weighted
   particles carry the posterior exactly) and read the street's mass m(τ).

The deficit D(τ) = 1 − m(τ) / m(0⁻) (m(0⁻) the street's prior mass) starts at about 1 − β and decays to 0.
The half-life is the first τ at which the probes' mean deficit is at most half its start; ``t90_s`` the
first τ at which it is at most a tenth. Streets are not equal: the per-probe half-lives' median and
quartiles are reported too (a street still short of half at ``horizon_s`` counts as longer than any; a
quartile among those is None). A street at the edge of the search area may never refill to its share: the
prior puts no mass outside the area, so less flows in than was there.
"""

from __future__ import annotations

import numpy as np

from cosim.agents.sensor import BinarySensor, Sensor
from cosim.belief.bank import ParticleBank
from cosim.world.network import RoadNetwork


def streets(net: RoadNetwork, edges: np.ndarray) -> list[np.ndarray]:
    """Each edge with its reverse (same end nodes swapped), if the street is two-way."""
    key = {(int(a), int(b)): e for e, (a, b) in enumerate(zip(net.from_node, net.to_node))}
    out = []
    for e in edges:
        r = key.get((int(net.to_node[e]), int(net.from_node[e])))
        out.append(np.array([e] if r is None or r == e else [e, r], dtype=np.int64))
    return out


def information_half_life(net: RoadNetwork, max_speed_mps: float, *, alpha: float = 0.01, beta: float = 0.05,
                          speed_noise_mps: float = 1.0, probes: int = 16, particles: int = 50_000,
                          dt: float = 0.5, check_s: float = 2.0, horizon_s: float = 3600.0,
                          seed: int = 0, sensor: Sensor | None = None, altitude_m: float = 40.0) -> dict:
    """The half-life of a look on ``net`` for a target of ``max_speed_mps`` (module docstring), seen by ``sensor``
    (default: the constant-rate camera of ``alpha``, ``beta``) at ``altitude_m``: a dict with
    ``half_life_s``, ``t90_s`` (None if censored at ``horizon_s``), the per-probe ``probe_half_life_s``
    (median, q25, q75), the start deficit ``deficit0`` and the ``curve`` (τ, mean deficit) sampled. The
    deficit is read every ``check_s`` (the times' resolution); the particles move ``dt`` at a time."""
    if not (max_speed_mps > 0 and dt > 0 and probes >= 1 and particles >= 1):
        raise ValueError("max_speed_mps, dt must be > 0 and probes, particles >= 1")
    rng = np.random.default_rng(seed)
    area = np.asarray(net.area_length, dtype=float)
    probe_edges = rng.choice(net.n_edges, size=probes, p=area / area.sum())
    cells = streets(net, probe_edges)
    bank = ParticleBank(net, probes, particles, max_speed_mps=max_speed_mps, speed_noise_mps=speed_noise_mps,
                        refresh_prob=0.0, rng=[np.random.default_rng(s) for s in rng.integers(0, 2**63, probes)])
    street = np.zeros((probes, net.n_edges))
    for i, c in enumerate(cells):
        street[i, c] = 1.0
    rows = np.arange(probes)[:, None]

    def mass() -> np.ndarray:  # each row's weight on its street
        return (bank.w * street[rows, bank.edge]).sum(axis=1)

    m0 = mass()
    sensor = BinarySensor(alpha, beta) if sensor is None else sensor
    lk_in, lk_out = sensor.factors(np.zeros(probes, dtype=np.int8), np.full(probes, float(altitude_m)))  # z = 0
    w = np.where(street[rows, bank.edge] > 0, lk_in[:, None], lk_out[:, None]) * bank.w
    bank.w = w / w.sum(axis=1, keepdims=True)
    d0 = float((1.0 - mass() / m0).mean())
    first_half = np.full(probes, np.nan)
    curve = [(0.0, d0)]
    half = t90 = None
    sub = max(1, int(round(check_s / dt)))
    for k in range(1, int(np.ceil(horizon_s / (sub * dt))) + 1):
        for _ in range(sub):
            bank.predict(dt)
        d = 1.0 - mass() / m0
        tau = k * sub * dt
        first_half[np.isnan(first_half) & (d <= d0 / 2)] = tau
        mean = float(d.mean())
        curve.append((tau, mean))
        if half is None and mean <= d0 / 2:
            half = tau
        if t90 is None and mean <= d0 / 10:
            t90 = tau
        if t90 is not None and not np.isnan(first_half).any():
            break
    # quartiles over the streets, a street still short of half at the horizon counted as longer than any
    q = [None if not np.isfinite(x) else float(x)
         for x in np.percentile(np.where(np.isnan(first_half), np.inf, first_half), [25, 50, 75], method="lower")]
    return {"max_speed_mps": float(max_speed_mps), "half_life_s": half, "t90_s": t90, "deficit0": d0,
            "probe_half_life_s": {"q25": q[0], "median": q[1], "q75": q[2]},
            "street_length_m": float(np.median([net.length[c].mean() for c in cells])),
            "probes": probes, "particles": particles, "curve": curve}
