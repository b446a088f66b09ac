"""A deliberately plain particle filter for ONE UAV: the benchmark baseline and a correctness oracle.

Same model as :class:`cosim.belief.particles.ParticleBank` (see its module docstring): road-graph motion with a
reflected speed random walk and a uniform successor at each junction, a uniform "refresh" mixture,
the Bernoulli camera likelihood (eq. 30-33), Bayes correction (eq. 3) with collapse recovery,
systematic resampling when N_eff = 1 / sum w^2 < threshold * N, and the edge histogram (eq. 6).

What "plain" means here: straightforward vectorised numpy over the N particles of one UAV, one UAV
at a time, no batching across UAVs, no compiled code, nothing cached beyond what the model needs.
It does not call ParticleBank, ``RoadNetwork.positions`` or :mod:`cosim.agents.camera`, so it checks them.

Random numbers: it draws from its generator in exactly the order ParticleBank does for one row:

* prior: ``random(N)`` (position along the network), ``random(N)`` (speed);
* predict: ``standard_normal(N)`` (if sigma > 0), then one ``random()`` for each particle that passed
  its edge's end, in particle order (a particle that crosses several junctions in one frame reuses
  the remainder ``u deg - j``), then, if refresh_prob > 0, ``geometric(p)`` gaps between the
  particles that jump (until one passes N), ``random(k)`` (where), ``random(k)`` (speed);
* update: nothing, except a collapse, which re-draws the prior;
* resampling: ``random()``.

So a ParticleBank and reference filters started from the same state give the same particles and
histograms when reference filter i draws from the same generator as the bank's row i (``rng[i]``:
each row has its own stream, so the order in which the bank's threads treat the rows does not matter).

Positions: the reference interpolates on the exact polylines; ``RoadNetwork.positions`` may use a
lookup table that cuts polyline corners by less than its sample step / 2 (exact on straight parts).
"""

from __future__ import annotations

import math

import numpy as np


class ReferenceFilter:
    """One UAV's particle filter over ``net`` with ``n_particles`` particles (plain numpy)."""

    def __init__(self, net, n_particles: int, *, max_speed_mps: float, speed_noise_mps: float = 1.0,
                 refresh_prob: float = 0.0, resample_threshold: float = 0.5, rng: np.random.Generator,
                 prior: bool = True):
        self.net = net
        self.N = int(n_particles)
        self.vmax = float(max_speed_mps)
        self.sigma = float(speed_noise_mps)
        self.refresh_prob = float(refresh_prob)
        self.resample_threshold = float(resample_threshold)
        self.rng = rng
        self.length = np.asarray(net.length, dtype=float)
        self.cum_len = np.cumsum(self.length)  # end of each edge along the concatenated network
        self.succ_ptr = np.asarray(net.succ_ptr)
        self.succ = np.asarray(net.succ)
        self.deg = np.diff(self.succ_ptr)
        # polyline vertices with their arc length from the start of the whole network
        self.shape_ptr = np.asarray(net.shape_ptr)
        self.shape_xy = np.asarray(net.shape_xy, dtype=float)
        self.shape_cum = np.asarray(net.shape_cum, dtype=float)
        edge_of_vertex = np.repeat(np.arange(len(self.length)), np.diff(self.shape_ptr))
        self.edge_start = self.cum_len - self.length
        self.vertex_g = self.edge_start[edge_of_vertex] + self.shape_cum
        self.edge = np.zeros(self.N, dtype=np.int32)
        self.s = np.zeros(self.N)
        self.v = np.zeros(self.N)
        self.w = np.full(self.N, 1.0 / self.N)
        self.resamples = 0
        self.collapses = 0
        if prior:
            self.uniform_prior()

    @classmethod
    def from_bank(cls, bank, i: int, rng: np.random.Generator) -> "ReferenceFilter":
        """A reference filter holding a copy of UAV ``i``'s particles of a ParticleBank."""
        f = cls(bank.net, bank.N, max_speed_mps=bank.vmax, speed_noise_mps=bank.sigma,
                refresh_prob=bank.refresh_prob, resample_threshold=bank.resample_threshold, rng=rng, prior=False)
        f.edge = bank.edge[i].copy()
        f.s = bank.s[i].copy()
        f.v = bank.v[i].copy()
        f.w = bank.w[i].copy()
        return f

    # ---------------------------------------------------------------- prior
    def uniform_points(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` points uniform over the network's length: edge indices and metres along the edge."""
        g = self.rng.random(n) * self.cum_len[-1]
        e = np.searchsorted(self.cum_len, g, side="right")
        e = np.minimum(e, len(self.length) - 1)
        s = np.clip(g - self.edge_start[e], 0.0, self.length[e])
        return e.astype(np.int32), s

    def uniform_prior(self) -> None:
        self.edge, self.s = self.uniform_points(self.N)
        self.v = self.rng.random(self.N) * self.vmax
        self.w = np.full(self.N, 1.0 / self.N)

    # -------------------------------------------------------------- predict
    def predict(self, dt: float) -> None:
        """Move every particle ``dt`` seconds along the road graph."""
        if self.sigma > 0:
            v = self.v + self.rng.standard_normal(self.N) * (self.sigma * math.sqrt(dt))
            v = np.abs(v)  # reflect at 0
            v = np.where(v > self.vmax, 2 * self.vmax - v, v)  # reflect at v_max
            self.v = np.clip(v, 0.0, self.vmax)
        s = self.s + self.v * dt
        e = self.edge.copy()
        past = np.nonzero(s > self.length[e])[0]
        u = np.empty(self.N)
        u[past] = self.rng.random(past.size)  # one junction uniform per particle that reaches a junction
        while past.size:  # carry the overshoot onto a uniformly chosen successor, as often as needed
            ep = e[past]
            s[past] -= self.length[ep]
            d = self.deg[ep]
            x = u[past] * d
            j = np.minimum(x.astype(np.int64), d - 1)
            u[past] = x - j  # the remainder is again uniform, independent of j: the next junction's draw
            e[past] = self.succ[self.succ_ptr[ep] + j]
            past = past[s[past] > self.length[e[past]]]
        self.s = s
        self.edge = e
        if self.refresh_prob > 0:
            # each particle jumps with probability p: geometric gaps between the ones that do
            who = []
            k = int(self.rng.geometric(self.refresh_prob)) - 1
            while k < self.N:
                who.append(k)
                k += int(self.rng.geometric(self.refresh_prob))
            if who:
                who = np.asarray(who)
                self.edge[who], self.s[who] = self.uniform_points(who.size)
                self.v[who] = self.rng.random(who.size) * self.vmax

    # --------------------------------------------------------------- update
    def positions(self) -> np.ndarray:
        """Ground points ``(N, 2)``: linear interpolation on each particle's edge polyline."""
        g = self.edge_start[self.edge] + np.clip(self.s, 0.0, self.length[self.edge])
        k = np.searchsorted(self.vertex_g, g, side="right") - 1
        k = np.clip(k, self.shape_ptr[self.edge], self.shape_ptr[self.edge + 1] - 2)  # a segment of this edge
        seg = self.shape_cum[k + 1] - self.shape_cum[k]
        t = np.where(seg > 0, (g - self.vertex_g[k]) / np.where(seg > 0, seg, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        return self.shape_xy[k] + t[:, None] * (self.shape_xy[k + 1] - self.shape_xy[k])

    def in_footprint(self, points: np.ndarray, xy, yaw: float, altitude_m: float, fov_deg) -> np.ndarray:
        """Which points fall in the camera's ground rectangle (centred below the UAV, along its yaw)."""
        half_along = altitude_m * math.tan(math.radians(fov_deg[1]) / 2.0)
        half_across = altitude_m * math.tan(math.radians(fov_deg[0]) / 2.0)
        dx = points[:, 0] - xy[0]
        dy = points[:, 1] - xy[1]
        c, s = math.cos(yaw), math.sin(yaw)
        along = dx * c + dy * s
        across = -dx * s + dy * c
        return (np.abs(along) <= half_along) & (np.abs(across) <= half_across)

    @staticmethod
    def likelihood(z: int, inside: np.ndarray, alpha: float, beta: float) -> np.ndarray:
        """p(z | particle), eq. 30-33."""
        if z == 1:
            return np.where(inside, 1.0 - beta, alpha)
        return np.where(inside, beta, 1.0 - alpha)

    def update(self, likelihood: np.ndarray) -> None:
        """w <- w p(z|x), normalised (eq. 3); all-zero weights re-seed the prior."""
        w = self.w * likelihood
        tot = w.sum()
        if not (tot > 0) or not np.isfinite(tot):
            self.collapses += 1
            self.uniform_prior()
            w = self.w
            tot = w.sum()
        self.w = w / tot

    def resample_if_needed(self) -> bool:
        """Systematic resampling when N_eff < threshold * N."""
        if 1.0 / np.sum(self.w * self.w) >= self.resample_threshold * self.N:
            return False
        cw = np.cumsum(self.w)
        cw[-1] = 1.0
        u = (self.rng.random() + np.arange(self.N)) / self.N
        idx = np.clip(np.searchsorted(cw, u, side="left"), 0, self.N - 1)
        self.edge = self.edge[idx]
        self.s = self.s[idx]
        self.v = self.v[idx]
        self.w = np.full(self.N, 1.0 / self.N)
        self.resamples += 1
        return True

    def histogram(self) -> np.ndarray:
        """Edge pmf E_w(e) (eq. 6)."""
        return np.bincount(self.edge, weights=self.w, minlength=len(self.length))

    # ----------------------------------------------------------------- step
    def step(self, dt: float, z: int, xy, yaw: float, altitude_m: float, *, alpha: float, beta: float,
             fov_deg) -> np.ndarray:
        """One camera frame: predict, camera update, resample when due; returns the edge pmf."""
        self.predict(dt)
        inside = self.in_footprint(self.positions(), xy, yaw, altitude_m, fov_deg)
        self.update(self.likelihood(int(z), inside, alpha, beta))
        self.resample_if_needed()
        return self.histogram()
