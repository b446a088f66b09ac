"""The filters' road-graph motion model (paper §2.1, the target's own model; docs/method.md): each particle drives
``s += v dt`` along its edge and carries its overshoot onto a successor at a junction — drawn uniformly (the paper's
``filter.motion = "random_turns"``), from a turn model P(next | edge) (``"turn_model"``), or towards a destination
of its own (``"destinations"``) — its speed a random walk reflected into [0, v_max]; a particle re-appears
uniformly anywhere on the network with probability ``refresh_prob`` per frame (against impoverishment). Also the
uniform prior of a row (:func:`prior_row`). Kernels of one row; the draws each makes are listed in
:meth:`cosim.belief.bank.ParticleBank.predict`."""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.channel import channel_reset

#: the speed models of the filters (``filter.speed``)
SPEED_MODELS = ("paper", "street")
#: the street speeds' relaxation time towards a street's speed, s (a car accelerating from a stop: u / TAU m/s²)
STREET_TAU_S = 2.0
#: the street speeds' spread about a street's speed, as a share of it (measured: SUMO's car capped at 8 m/s drives
#: at 7.64 m/s on average downtown, its 10th percentile 6.99: about 0.1 of the speed)
STREET_SPEED_SD = 0.1


class StreetSpeeds(NamedTuple):
    """The street speed model (``filter.speed = "street"``; :func:`street_speeds`): per edge its street speed
    ``u_edge`` (m/s), and at its end junction the probability ``stop_p`` that a car stops there and the mean
    ``stop_mean`` (s) of its wait; ``tau`` the speed's relaxation time (s)."""

    u_edge: np.ndarray
    stop_p: np.ndarray
    stop_mean: np.ndarray
    tau: float
    speed_sd: float

    def fields(self, wait: np.ndarray) -> tuple:
        """The :data:`~cosim.belief.structs.FILTER_FIELDS` of the model, with the particles' ``wait`` array."""
        return (self.u_edge, self.stop_p, self.stop_mean, wait, float(self.tau), float(self.speed_sd))


#: the FILTER_FIELDS of the paper's speeds: the street model's arrays empty
NO_STREET = (np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((1, 0)), 1.0, 0.0)


def street_speeds(net, max_speed_mps: float, stop_prob: float, wait_s: float,
                  red_prob: float = 0.5) -> StreetSpeeds:
    """The street model of ``net`` for a car of top speed ``max_speed_mps`` (docs/method.md, "Street speeds"): a
    car drives each edge at ``min(speed limit, max_speed_mps)`` and at the junction at its end stops with
    probability ``stop_prob`` for an exponential wait of mean ``wait_s`` (yielding, turning); at a junction with
    traffic lights (:attr:`RoadNetwork.signals`) it stops with ``red_prob`` (the red share of the cycle) for a wait
    of mean a quarter of the light's cycle (uniform over the half cycle it is red)."""
    u = np.minimum(np.asarray(net.speed_limit, dtype=np.float64), float(max_speed_mps))
    lit, cycle = net.signals
    end = np.asarray(net.to_node)
    p = np.where(lit[end], float(red_prob), float(stop_prob))
    mean = np.where(lit[end], cycle[end] / 4.0, float(wait_s))
    return StreetSpeeds(np.ascontiguousarray(u), np.ascontiguousarray(p, dtype=np.float64),
                        np.ascontiguousarray(mean, dtype=np.float64), STREET_TAU_S, STREET_SPEED_SD)

@numba.njit(cache=True, inline="always")
def uniform_point(gen, cum_len, length):  # pragma: no cover
    """One point uniform over the network's length: (edge, s). One ``random()`` draw."""
    g = gen.random() * cum_len[-1]
    e = np.searchsorted(cum_len, g, side="right")
    if e > cum_len.shape[0] - 1:
        e = cum_len.shape[0] - 1
    ss = g - (cum_len[e] - length[e])
    return e, min(max(ss, 0.0), length[e])


#: the destinations model: a particle with no route to its destination draws again at most this often, then
#: takes a uniform turn (cosim.world.routes: a net where some destinations cannot be reached from some edges)
MAX_DEST_DRAWS = 64


@numba.njit(cache=True, inline="always")
def draw_dest(gen, nh_cum):  # pragma: no cover
    """A destination index drawn with the destinations' weights: one ``random()``, the first j with
    ``u < nh_cum[j]``."""
    j = np.searchsorted(nh_cum, gen.random(), side="right")
    return min(j, nh_cum.shape[0] - 1)


@numba.njit(cache=True)
def prior_row(gen, i, F):  # pragma: no cover
    """Row i to the uniform prior: ``random(N)`` positions, then ``random(N)`` speeds (then with the
    destinations model ``random(N)`` destinations, :func:`draw_dest`), weights 1/N."""
    edge, s, v, w, cum, lens, vmax = F.edge, F.s, F.v, F.w, F.prior_cum, F.prior_len, F.vmax
    N = edge.shape[1]
    for k in range(N):
        e, ss = uniform_point(gen, cum, lens)
        edge[i, k] = e
        s[i, k] = ss
    for k in range(N):
        v[i, k] = gen.random() * vmax
    if F.nh_next.shape[0] > 0:
        for k in range(N):
            F.dest[i, k] = draw_dest(gen, F.nh_cum)
    for k in range(F.wait.shape[1]):
        F.wait[i, k] = 0.0
    for k in range(N):
        channel_reset(i, k, F)
    for k in range(N):
        w[i, k] = 1.0 / N


@numba.njit(cache=True)
def predict_row(gen, i, F, who, dt, sigma_sqrt_dt, net):  # pragma: no cover
    """Road-graph motion of row i of ``F.edge, F.s, F.v`` (and with the destinations model, ``F.nh_next`` not
    empty, ``F.dest``) in place (see :meth:`~cosim.belief.bank.ParticleBank.predict` for the draws). ``F`` is any
    struct with the particle fields ``edge``, ``s``, ``v``, ``dest`` and the model's ``vmax``, ``refresh_p``,
    ``turn_cum``, ``nh_next``, ``nh_cum`` (a bank's :class:`~cosim.belief.structs.FilterArrays`, the belief
    worker's by-value copy, the eig planner's look-ahead sample).

    ``who`` is scratch of N int64: first the particles past their edge's end, then the ones that re-appear.
    """
    edge, s, v, dest, vmax, refresh_p = F.edge, F.s, F.v, F.dest, F.vmax, F.refresh_p
    turn_cum, nh_next, nh_cum = F.turn_cum, F.nh_next, F.nh_cum
    length, succ_ptr, succ, deg = net.length, net.succ_ptr, net.succ, net.deg
    N = edge.shape[1]
    m = 0
    turn = turn_cum.shape[0] > 0
    to_dest = nh_next.shape[0] > 0
    noise = sigma_sqrt_dt > 0.0
    street = F.u_edge.shape[0] > 0  # filter.speed = "street" (module docstring)
    u_edge, stop_p, stop_mean, wait, relax = F.u_edge, F.stop_p, F.stop_mean, F.wait, dt / F.tau
    sd_dt = F.speed_sd * math.sqrt(2.0 * dt / F.tau) if street else 0.0  # (the OU noise per frame, per m/s of u)
    for k in range(N):
        vv = v[i, k]
        if street:
            wt = wait[i, k]
            if wt > 0.0:  # stopped at its edge's end (a red light, a yield)
                wt -= dt
                if wt > 0.0:
                    wait[i, k] = wt
                    continue
                wait[i, k] = -1.0  # released: it crosses at its next arrival without stopping again
            u = u_edge[edge[i, k]]  # towards the street's speed, spread sd = speed_sd * u (Ornstein-Uhlenbeck)
            vv = min(max(vv + (u - vv) * relax + gen.standard_normal() * sd_dt * u, 0.0), vmax)
            v[i, k] = vv
        elif noise:
            vv = abs(vv + gen.standard_normal() * sigma_sqrt_dt)  # reflect at 0
            if vv > vmax:
                vv = 2.0 * vmax - vv  # reflect at v_max
            vv = min(max(vv, 0.0), vmax)
            v[i, k] = vv
        ss = s[i, k] + vv * dt
        s[i, k] = ss
        if ss > length[edge[i, k]]:
            who[m] = k
            m += 1
    for r in range(m):  # particles past their edge's end: one uniform each, in particle order
        k = who[r]
        e = edge[i, k]
        ss = s[i, k]
        if street:  # at the junction: stop with the junction's probability (one uniform), then wait
            if wait[i, k] < 0.0:
                wait[i, k] = 0.0
            elif gen.random() < stop_p[e]:
                s[i, k] = length[e]
                v[i, k] = 0.0
                wait[i, k] = gen.standard_exponential() * stop_mean[e]
                continue
        if to_dest:  # the fastest route to its destination; a new one on arrival or without a route
            j = dest[i, k]
            while ss > length[e]:
                ss -= length[e]
                nx = nh_next[e, j]
                tries = 0
                while nx < 0 and tries < MAX_DEST_DRAWS:
                    j = draw_dest(gen, nh_cum)
                    nx = nh_next[e, j]
                    tries += 1
                if nx < 0:  # no destination it drew can be reached from here: a uniform turn
                    d = deg[e]
                    q = int(gen.random() * d)
                    nx = succ[succ_ptr[e] + min(q, d - 1)]
                e = nx
            dest[i, k] = j
            edge[i, k] = e
            s[i, k] = ss
            continue
        u = gen.random()
        while ss > length[e]:
            ss -= length[e]
            d = deg[e]
            if turn:  # the turn model: the slot whose cumulative interval holds u
                p0 = succ_ptr[e]
                j = 0
                while j < d - 1 and u >= turn_cum[p0 + j]:
                    j += 1
                lo = turn_cum[p0 + j - 1] if j > 0 else 0.0
                u = min(max((u - lo) / (turn_cum[p0 + j] - lo), 0.0), 1.0 - 1e-16)  # again uniform, independent
            else:
                x = u * d
                j = int(x)
                if j >= d:
                    j = d - 1
                u = x - j  # the remainder is again uniform and independent of j: the next junction's
            e = succ[succ_ptr[e] + j]
        edge[i, k] = e
        s[i, k] = ss
    if refresh_p > 0.0:  # i.i.d. Bernoulli(p) per particle, by geometric gaps between the chosen ones
        cum_len = net.cum_len
        m = 0
        k = -1
        while True:
            k += gen.geometric(refresh_p)
            if k >= N:
                break
            who[m] = k
            m += 1
        for r in range(m):
            e, ss = uniform_point(gen, cum_len, length)
            edge[i, who[r]] = e
            s[i, who[r]] = ss
        for r in range(m):
            v[i, who[r]] = gen.random() * vmax
        if street:
            for r in range(m):
                wait[i, who[r]] = 0.0
        for r in range(m):
            channel_reset(i, who[r], F)
        if to_dest:
            for r in range(m):
                dest[i, who[r]] = draw_dest(gen, nh_cum)
