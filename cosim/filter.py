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

import math

import numba
import numpy as np

from .network import RoadNetwork

_EMPTY2 = np.zeros((0, 0))


@numba.njit(cache=True)
def _move(edge, s, v, noise, u_turn, dt, vmax, sigma_sqrt_dt, length, succ_ptr, succ, deg):  # pragma: no cover
    """Road-graph motion of all particles in place (see :meth:`ParticleBank.predict`)."""
    U, N = edge.shape
    use_noise = noise.shape[0] > 0
    for i in range(U):
        for k in range(N):
            vv = v[i, k]
            if use_noise:
                vv = abs(vv + noise[i, k] * sigma_sqrt_dt)  # reflect at 0
                if vv > vmax:
                    vv = 2.0 * vmax - vv  # reflect at v_max
                vv = min(max(vv, 0.0), vmax)
                v[i, k] = vv
            e = edge[i, k]
            ss = s[i, k] + vv * dt
            u = u_turn[i, k]
            while ss > length[e]:
                ss -= length[e]
                d = deg[e]
                x = u * d
                j = int(x)
                if j >= d:
                    j = d - 1
                u = x - j
                e = succ[succ_ptr[e] + j]
            edge[i, k] = e
            s[i, k] = ss


@numba.njit(cache=True)
def _systematic(rows, u0, w, edge, s, v):  # pragma: no cover
    """Systematic resampling of the given rows in place: particle k of a row copies the first j whose
    cumulative weight reaches (u0 + k) / N (a merge walk, equal to searchsorted on the cumsum)."""
    N = w.shape[1]
    idx = np.empty(N, dtype=np.int64)
    e2 = np.empty(N, dtype=edge.dtype)
    s2 = np.empty(N)
    v2 = np.empty(N)
    for r in range(rows.shape[0]):
        i = rows[r]
        j = 0
        c = w[i, 0]
        for k in range(N):
            target = (u0[r] + k) / N
            while c < target and j < N - 1:
                j += 1
                c += w[i, j]
            idx[k] = j
        for k in range(N):
            e2[k] = edge[i, idx[k]]
            s2[k] = s[i, idx[k]]
            v2[k] = v[i, idx[k]]
        for k in range(N):
            edge[i, k] = e2[k]
            s[i, k] = s2[k]
            v[i, k] = v2[k]


@numba.njit(cache=True)
def _observe(edge, s, w, lut_ptr, lut_inv_step, lut_last, lut_x, lut_y, cx, cy, cos_yaw, sin_yaw, half_along,
             half_across, lk_in, lk_out):  # pragma: no cover
    """Multiply weights by the camera likelihood in place; returns each UAV's new weight sum."""
    U, N = edge.shape
    tot = np.zeros(U)
    for i in range(U):
        acc = 0.0
        for k in range(N):
            e = edge[i, k]
            f = s[i, k] * lut_inv_step[e]
            j = int(f)
            if j > lut_last[e]:
                j = lut_last[e]
            if j < 0:
                j = 0
            t = f - j
            if t < 0.0:
                t = 0.0
            elif t > 1.0:
                t = 1.0
            q = lut_ptr[e] + j
            x = lut_x[q] + t * (lut_x[q + 1] - lut_x[q])
            y = lut_y[q] + t * (lut_y[q + 1] - lut_y[q])
            dx = x - cx[i]
            dy = y - cy[i]
            a = dx * cos_yaw[i] + dy * sin_yaw[i]
            b = -dx * sin_yaw[i] + dy * cos_yaw[i]
            if abs(a) <= half_along[i] and abs(b) <= half_across[i]:
                ww = w[i, k] * lk_in[i]
            else:
                ww = w[i, k] * lk_out[i]
            w[i, k] = ww
            acc += ww
        tot[i] = acc
    return tot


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
        """Propagate every particle ``dt`` seconds with the road-graph motion model.

        Random numbers, in this order: ``standard_normal((U, N))`` for the speeds (if σ > 0),
        ``random((U, N))`` for the junction choices (one uniform per particle: when a particle crosses
        several junctions in one frame the fractional remainder ``u·deg − j`` serves as the next
        uniform, which is again uniform and independent of the choice ``j``), then, if
        ``refresh_prob > 0``, ``binomial(U·N, p)`` particles chosen by
        ``choice(U·N, k, replace=False)`` re-drawn uniformly (``random(k)`` position, ``random(k)``
        speed).
        """
        shape = self.v.shape
        noise = self.rng.standard_normal(shape) if self.sigma > 0 else None
        u_turn = self.rng.random(shape)
        _move(self.edge, self.s, self.v, noise if noise is not None else _EMPTY2, u_turn, float(dt), self.vmax,
              self.sigma * math.sqrt(dt) if noise is not None else 0.0, self.net.length, self._succ_ptr, self._succ,
              self._deg)
        if self.refresh_prob > 0:
            total = self.U * self.N
            k = int(self.rng.binomial(total, self.refresh_prob))
            if k:
                flat = self.rng.choice(total, size=k, replace=False)
                ne, ns = self._uniform_positions(k)
                rows, cols = np.divmod(flat, self.N)
                self.edge[rows, cols] = ne
                self.s[rows, cols] = ns
                self.v[rows, cols] = self.rng.random(k) * self.vmax

    # --------------------------------------------------------------- update
    def positions(self) -> np.ndarray:
        """Ground points ``(U, N, 2)`` of all particles."""
        return self.net.positions(self.edge, self.s)

    def observe(self, z: np.ndarray, uav_xy: np.ndarray, yaw: np.ndarray, half_along: np.ndarray,
                half_across: np.ndarray, alpha: float, beta: float) -> None:
        """Camera correction of every filter in one pass (eq. 3 with eq. 30-33).

        Equivalent to ``update(Cameras.likelihood(z, in_footprint(positions(), ...)))`` without the
        ``(U, N)`` temporaries: a particle inside UAV i's footprint is weighted by ``1-β`` (z=1) or
        ``β`` (z=0), one outside by ``α`` (z=1) or ``1-α`` (z=0); then weights are renormalised.
        """
        z1 = np.asarray(z) == 1
        lk_in = np.where(z1, 1.0 - beta, beta).astype(np.float64)
        lk_out = np.where(z1, alpha, 1.0 - alpha).astype(np.float64)
        net = self.net
        tot = _observe(self.edge, self.s, self.w, *net.lut,
                       np.ascontiguousarray(uav_xy[:, 0], dtype=np.float64),
                       np.ascontiguousarray(uav_xy[:, 1], dtype=np.float64), np.cos(yaw), np.sin(yaw),
                       np.broadcast_to(np.asarray(half_along, dtype=np.float64), (self.U,)).copy(),
                       np.broadcast_to(np.asarray(half_across, dtype=np.float64), (self.U,)).copy(), lk_in, lk_out)
        self._normalise(tot)

    def update(self, likelihood: np.ndarray) -> None:
        """Bayes correction (eq. 3) with ``likelihood (U, N)``; recovers from weight collapse."""
        self.w *= likelihood
        self._normalise(self.w.sum(axis=1))

    def _normalise(self, tot: np.ndarray) -> None:
        """Divide each UAV's weights by their sum ``tot``; a UAV whose weights all vanished restarts."""
        bad = ~(tot > 0) | ~np.isfinite(tot)
        if bad.any():
            for i in np.nonzero(bad)[0]:
                self.collapses[i] += 1
                self.uniform_prior(int(i))  # the likelihood was of the old positions: start afresh, uniform
            tot = np.where(bad, 1.0, tot)
        self.w /= tot[:, None]

    def n_eff(self) -> np.ndarray:
        return 1.0 / np.sum(self.w * self.w, axis=1)

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the UAVs whose N_eff < threshold · N; returns which resampled."""
        need = self.n_eff() < self.resample_threshold * self.N
        rows = np.nonzero(need)[0]
        if rows.size == 0:
            return need
        _systematic(rows.astype(np.int64), self.rng.random(rows.size), self.w, self.edge, self.s, self.v)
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
                # relocate the lowest-weight particles (argpartition: O(N), deterministic)
                post = self.w[i] * fused[e] / np.where(own[e] > 0, own[e], 1.0)
                # never empty an edge the fused pmf keeps: its first particle stays
                post[np.unique(e, return_index=True)[1]] = np.inf
                moved = min(moved, int(np.isfinite(post).sum()))
            if moved:
                victims = np.argpartition(post, moved - 1)[:moved]
                new_e = np.repeat(missing, counts)[:moved].astype(np.int32)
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


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the filter kernels on tiny inputs; draws no random numbers."""
    e = np.zeros((1, 1), dtype=np.int32)
    s = np.zeros((1, 1))
    v = np.zeros((1, 1))
    w = np.ones((1, 1))
    one = np.ones(1)
    ptr = np.array([0, 2], dtype=np.int64)
    _move(e, s, v, np.zeros((1, 1)), np.zeros((1, 1)), 0.0, 1.0, 0.0, one, ptr[:2] * 0 + np.array([0, 1]),
          np.zeros(1, dtype=np.int32), np.ones(1, dtype=np.int64))
    _observe(e, s, w, ptr, one, np.zeros(1, dtype=np.int64), np.zeros(2), np.zeros(2), np.zeros(1), np.zeros(1),
             one, np.zeros(1), one, one, one, one)
    _systematic(np.zeros(1, dtype=np.int64), np.zeros(1), w, e, s, v)
