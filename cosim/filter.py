"""Particle filters over the road graph: one per UAV, batched in arrays ``[U, N]`` (paper §2.1, §3.2).

State of particle k of UAV i (the paper's θ = {e, p, v}, with p in metres instead of [0, 1]):
``edge[i, k]`` (int32), ``s[i, k]`` metres along the edge's polyline, ``v[i, k]`` m/s, and a
normalised weight ``w[i, k]``.

Motion model (the target's own model): ``s += v dt``; at an edge's end the particle carries its
overshoot onto a successor drawn uniformly (``succ[succ_ptr[e] + floor(u deg[e])]``), as the target
chooses at junctions; the speed follows a random walk ``v += N(0, σ² dt)`` reflected into
``[0, v_max]``. A particle also *re-appears* uniformly anywhere on the network with probability
``refresh_prob`` per frame (a mixture motion model). Without it, many frames of z = 0 plus resampling
can leave no particle where the target really is, and the filter would never find it again.

Correction (eq. 3): ``w ← w p(z | x)`` with the camera likelihood of :mod:`cosim.sensing`, then
normalised. If every weight collapses to zero (e.g. α = 0 and a detection with no particle in the
footprint), the filter re-seeds that UAV uniformly over the network with uniform weights and counts
the event in ``collapses`` (documented recovery, never a division by zero); the next frame corrects it.

Resampling: systematic, when N_eff = 1 / Σ w² falls below ``resample_threshold · N`` (the paper's
eq. 4 drops the square; we use the usual definition).

Edge histogram E_w(i, e) (eq. 6): one ``np.bincount`` over all UAVs.
"""

from __future__ import annotations

import numpy as np

from .network import RoadNetwork


class ParticleBank:
    """All UAVs' particle filters.

    Parameters
    ----------
    net : road network.
    n_uavs, n_particles : U, N.
    max_speed_mps : the target's maximum speed (known to the filters).
    speed_noise_mps : σ of the speed random walk, m/s per sqrt(s).
    refresh_prob : per-particle, per-frame probability of re-appearing uniformly on the network.
    rng : the filters' generator.
    """

    def __init__(self, net: RoadNetwork, n_uavs: int, n_particles: int, *, max_speed_mps: float,
                 speed_noise_mps: float = 1.0, refresh_prob: float = 0.0, resample_threshold: float = 0.5,
                 rng: np.random.Generator):
        self.net = net
        self.U = int(n_uavs)
        self.N = int(n_particles)
        self.vmax = float(max_speed_mps)
        self.sigma = float(speed_noise_mps)
        self.refresh_prob = float(refresh_prob)
        self.resample_threshold = float(resample_threshold)
        self.rng = rng
        self._cum_len = np.cumsum(net.length)
        self._succ_ptr = net.succ_ptr
        self._succ = net.succ
        self._deg = net.out_degree
        self.edge = np.empty((self.U, self.N), dtype=np.int32)
        self.s = np.empty((self.U, self.N))
        self.v = np.empty((self.U, self.N))
        self.w = np.full((self.U, self.N), 1.0 / self.N)
        self.resamples = np.zeros(self.U, dtype=np.int64)
        self.collapses = np.zeros(self.U, dtype=np.int64)
        self.uniform_prior()

    # ---------------------------------------------------------------- prior
    def _uniform_positions(self, shape) -> tuple[np.ndarray, np.ndarray]:
        """Points drawn uniformly over the network's length: (edge, s)."""
        g = self.rng.random(shape) * self._cum_len[-1]
        e = np.searchsorted(self._cum_len, g, side="right")
        e = np.minimum(e, self.net.n_edges - 1)
        start = self._cum_len[e] - self.net.length[e]
        s = np.clip(g - start, 0.0, self.net.length[e])
        return e.astype(np.int32), s

    def uniform_prior(self, uav: int | None = None) -> None:
        """Reset UAV ``uav`` (or all) to the uniform prior over the network's length."""
        rows = slice(None) if uav is None else slice(uav, uav + 1)
        shape = self.edge[rows].shape
        e, s = self._uniform_positions(shape)
        self.edge[rows] = e
        self.s[rows] = s
        self.v[rows] = self.rng.random(shape) * self.vmax
        self.w[rows] = 1.0 / self.N

    # -------------------------------------------------------------- predict
    def predict(self, dt: float) -> None:
        """Propagate every particle ``dt`` seconds with the road-graph motion model."""
        shape = self.v.shape
        if self.sigma > 0:
            v = self.v + self.rng.standard_normal(shape) * (self.sigma * np.sqrt(dt))
            v = np.abs(v)  # reflect at 0
            v = np.where(v > self.vmax, 2 * self.vmax - v, v)  # reflect at v_max
            self.v = np.clip(v, 0.0, self.vmax)
        s = self.s + self.v * dt
        e = self.edge
        length = self.net.length
        over = s > length[e]
        while over.any():
            idx = np.nonzero(over)
            ee = e[idx]
            s[idx] -= length[ee]
            u = self.rng.random(ee.shape[0])
            pick = self._succ_ptr[ee] + (u * self._deg[ee]).astype(np.int64)
            e[idx] = self._succ[pick]
            sub = s[idx] > length[e[idx]]
            over = np.zeros(shape, dtype=bool)
            over[idx[0][sub], idx[1][sub]] = True
        self.s = s
        self.edge = e
        if self.refresh_prob > 0:
            jump = self.rng.random(shape) < self.refresh_prob
            n = int(jump.sum())
            if n:
                ne, ns = self._uniform_positions(n)
                self.edge[jump] = ne
                self.s[jump] = ns
                self.v[jump] = self.rng.random(n) * self.vmax

    # --------------------------------------------------------------- update
    def positions(self) -> np.ndarray:
        """Ground points ``(U, N, 2)`` of all particles."""
        return self.net.positions(self.edge, self.s)

    def update(self, likelihood: np.ndarray) -> None:
        """Bayes correction (eq. 3) with ``likelihood (U, N)``; recovers from weight collapse."""
        w = self.w * likelihood
        tot = w.sum(axis=1)
        bad = ~(tot > 0) | ~np.isfinite(tot)
        if bad.any():
            for i in np.nonzero(bad)[0]:
                self.collapses[i] += 1
                self.uniform_prior(int(i))
                w[i] = self.w[i]  # the likelihood was of the old positions: start afresh, uniform
            tot = w.sum(axis=1)
        self.w = w / tot[:, None]

    def n_eff(self) -> np.ndarray:
        return 1.0 / np.sum(self.w * self.w, axis=1)

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the UAVs whose N_eff < threshold · N; returns which resampled."""
        need = self.n_eff() < self.resample_threshold * self.N
        rows = np.nonzero(need)[0]
        if rows.size == 0:
            return need
        R = rows.size
        cw = np.cumsum(self.w[rows], axis=1)
        cw[:, -1] = 1.0
        cw += np.arange(R)[:, None]  # rows side by side: one searchsorted for all
        u = (self.rng.random(R)[:, None] + np.arange(self.N)[None, :]) / self.N + np.arange(R)[:, None]
        idx = np.searchsorted(cw.ravel(), u.ravel(), side="left").reshape(R, self.N) - (np.arange(R) * self.N)[:, None]
        idx = np.clip(idx, 0, self.N - 1)
        self.edge[rows] = np.take_along_axis(self.edge[rows], idx, axis=1)
        self.s[rows] = np.take_along_axis(self.s[rows], idx, axis=1)
        self.v[rows] = np.take_along_axis(self.v[rows], idx, axis=1)
        self.w[rows] = 1.0 / self.N
        self.resamples[rows] += 1
        return need

    # ------------------------------------------------------------ histogram
    def histogram(self) -> np.ndarray:
        """Edge pmfs E_w(i, e) (eq. 6) of all UAVs, ``(U, E)``."""
        E = self.net.n_edges
        flat = self.edge + (np.arange(self.U, dtype=np.int64) * E)[:, None]
        return np.bincount(flat.ravel(), weights=self.w.ravel(), minlength=self.U * E).reshape(self.U, E)

    def histogram_one(self, i: int) -> np.ndarray:
        return np.bincount(self.edge[i], weights=self.w[i], minlength=self.net.n_edges)

    # --------------------------------------------------------------- fusion
    def apply_pmf(self, i: int, fused: np.ndarray, own: np.ndarray | None = None) -> int:
        """Reweight UAV ``i``'s particles so its edge histogram equals ``fused`` (eq. 28).

        ``w_k ← w_k F(e_k) / E_w(i, e_k)``. Mass that ``fused`` puts on edges where UAV i has no
        particle would vanish under eq. 28, so particles are moved there (uniform along the edge):
        the lowest-weight particles are relocated, each new edge getting about ``F(e) N`` of them (at
        least one), and every edge's particles are finally scaled to sum to ``F(e)``. Returns the
        number of particles relocated.
        """
        own = self.histogram_one(i) if own is None else own
        e = self.edge[i]
        missing = np.nonzero((own <= 0) & (fused > 0))[0]
        moved = 0
        if missing.size:
            counts = np.maximum(1, np.floor(fused[missing] * self.N + 0.5)).astype(np.int64)
            cap = self.N // 2
            if counts.sum() > cap:
                # too many empty edges to give each a particle: keep the heaviest ones
                order = np.argsort(-fused[missing], kind="stable")
                keep = order[np.cumsum(counts[order]) <= cap]
                missing, counts = missing[keep], counts[keep]
            moved = int(counts.sum())
            if moved:
                # relocate the lowest-weight particles (ties by index: deterministic)
                victims = np.argsort(self.w[i] * fused[e] / np.where(own[e] > 0, own[e], 1.0), kind="stable")[:moved]
                new_e = np.repeat(missing, counts).astype(np.int32)
                self.edge[i, victims] = new_e
                self.s[i, victims] = self.rng.random(moved) * self.net.length[new_e]
                self.v[i, victims] = self.rng.random(moved) * self.vmax
                self.w[i, victims] = 1.0
                e = self.edge[i]
        # scale each edge's particles to sum to fused(e); within an edge the weights keep their ratios
        cur = np.bincount(e, weights=self.w[i], minlength=self.net.n_edges)
        ratio = np.where(cur > 0, fused / np.where(cur > 0, cur, 1.0), 0.0)
        w = self.w[i] * ratio[e]
        tot = w.sum()
        if not tot > 0 or not np.isfinite(tot):
            self.collapses[i] += 1
            self.uniform_prior(i)
            return moved
        self.w[i] = w / tot
        return moved
