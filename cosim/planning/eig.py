"""The expected-information planner ``"eig"``: what the camera will see along the path, while the target moves.

The paper's planner (:mod:`cosim.planning.mi`) scores whole-edge masses against C_opt. This one scores
each candidate path by the camera frames the UAV will take along it (docs/method.md, "The eig planner"):

1. **Look-ahead sample.** M particles (``planner.samples``, default 128) are drawn from the UAV's own
   filter by systematic resampling and propagated with the filter's own motion model (speed random walk,
   uniform turns at junctions; no re-appearance) to the time of each camera frame of the horizon
   (``planner.horizon_s`` at ``camera.rate_hz``). All draws come from the planner's own stream: the
   filters' streams do not change.
2. **Frames along a path.** The UAV flies the path at ``agents.speed_mps`` from its junction; frame k is
   taken at distance ``v (τ_0 + k Δ)`` along it (τ_0: time to the next frame tick, Δ = 1 / rate), with the
   footprint of the cruise altitude oriented along the road there.
3. **Score** of the frames, along the branch on which no frame has detected anything yet (the search
   ends, or the UAV plans again, after a detection): with the look-ahead weights w conditioned on the
   earlier frames' z = 0, C_k = Σ_{m in footprint k} w_m / Σ w_m,

   - ``score = "eig"`` (default): S = Σ_k P(z_<k = 0) · I(C_k), I the binary-sensor mutual information
     of eq. 33 (:func:`~cosim.planning.mi.binary_mi`), P(z_k = 0 | z_<k = 0) = C_k β + (1 − C_k)(1 − α);
   - ``score = "detect"``: S = Σ_k P(z_<k = 0) · C_k (1 − β), the probability that the first detection
     along the path is a true one (the "not yet detected" map).

   then w_m ← w_m · β / (1 − α) inside footprint k (the z = 0 update; outside weights keep their value).
4. **Team coordination** (``planner.team``, :mod:`cosim.planning.team`): with ``"sequential"``, before
   scoring, the latest plan received from each team mate is swept the same way (its frames from where it is
   now, along the rest of its plan, within the horizon) and applied to w as z = 0 looks that will happen; with
   ``"partition"``, the weights of the particles outside this UAV's cell are multiplied by
   ``planner.partition_weight`` before the sample is drawn.
5. **Candidates**: chains of directed edges from the junction, vertices distinct except a final return
   to the start (as eq. 39), ending at ``planner.horizon_edges`` edges or with the edge during which
   ``horizon_s`` of flight is reached, whichever comes first. Expanded level by level: exhaustive while a
   level holds at most ``planner.beam`` (256) partial paths, beyond that the ``beam`` best partial scores
   (a beam search: the score only grows along a path). κ (eq. 38) is lexicographic: a path over an edge
   within r_c of a known team mate is taken only when every path meets one. Ties (within 1e-12
   relative) are broken uniformly with the planner's stream. When no candidate sees any look-ahead
   mass (every score 0), the UAV heads for the mass: the path whose end is nearest, on a kernel of width
   ``v · horizon_s``, to the look-ahead particles at the horizon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.agents.sensor import entropy_nb, mi_nb, miss_nb, miss_ratio_nb, true_hit_nb
from cosim.belief.motion import predict_row
from cosim.planning.base import Planner, PlannerContext, PlanView
from cosim.world.network import RoadNetwork, lut_point, lut_segment

SCORES = ("eig", "detect")
#: the eig planner's own settings (``planner.*`` keys; the scenario's defaults)
DEFAULT_HORIZON_S = 20.0
DEFAULT_SAMPLES = 128
DEFAULT_BEAM = 256
DEFAULT_SCORE = "eig"
KAPPA_PENALTY = 1.0e6  # per flagged edge: larger than any score (a score is at most n_frames nats)
TIE_RTOL = 1e-12
_compiled = False


class SweepCamera(NamedTuple):
    """The camera as the sweeps see it: frame period (s), flight speed (m/s), footprint half sizes (m), the sensor's
    rates (at the UAV's height: :meth:`EIGPlanner.camera_at`) and the target's top speed (m/s)."""

    frame_dt: float
    speed: float
    along: float
    across: float
    alpha: float
    beta: float
    vmax: float


class SearchLimits(NamedTuple):
    """What bounds a plan's candidates: the most edges (``planner.horizon_edges``), the most distance flown (m), the
    most partial paths kept per level (``planner.beam``), and the score's mode (0 eig, 1 detect)."""

    max_edges: int
    max_dist: float
    beam: int
    mode: int


class Frames(NamedTuple):
    """A plan's look-ahead in the kernels: sample positions ``px, py (M, K)`` at the K frame times, and the
    time from now to the first frame (s)."""

    px: np.ndarray
    py: np.ndarray
    n_frames: int
    first_off: float


# ------------------------------------------------------------------------------- look-ahead sample
def systematic_sample(w: np.ndarray, m: int, u0: float) -> np.ndarray:
    """Indices of ``m`` draws from weights ``w`` by systematic resampling with offset ``u0`` in [0, 1)."""
    c = np.cumsum(np.asarray(w, dtype=np.float64))
    c /= c[-1]
    idx = np.searchsorted(c, (u0 + np.arange(m)) / m, side="right")
    return np.minimum(idx, len(c) - 1)


#: the look-ahead's turns: uniform, the paper's model (``filter.motion = "turn_model"`` or ``"destinations"`` is
#: not passed here: docs/method.md)
NO_TURN_MODEL = np.zeros(0)


class Sample(NamedTuple):
    """The look-ahead sample as the filters' motion model takes it (:func:`cosim.belief.motion.predict_row`, row 0):
    the particles ``edge`` int32 (1, M), ``s``, ``v`` (1, M), no destinations, the target's top speed, no
    re-appearance, the paper's uniform turns and its speeds."""

    edge: np.ndarray
    s: np.ndarray
    v: np.ndarray
    dest: np.ndarray
    vmax: float
    refresh_p: float
    turn_cum: np.ndarray
    nh_next: np.ndarray
    nh_cum: np.ndarray
    u_edge: np.ndarray
    stop_p: np.ndarray
    stop_mean: np.ndarray
    wait: np.ndarray
    tau: float
    speed_sd: float
    lacc: np.ndarray  # (1, 0, M): no channel-rule factors to carry


def make_sample(edge: np.ndarray, s: np.ndarray, v: np.ndarray, vmax: float) -> Sample:
    """A :class:`Sample` of the look-ahead particles ``edge, s, v`` (1, M) for a target of top speed ``vmax``."""
    return Sample(edge, s, v, np.zeros((1, 0), dtype=np.int32), float(vmax), 0.0, NO_TURN_MODEL,
                  np.zeros((0, 0), dtype=np.int32), NO_TURN_MODEL, NO_TURN_MODEL, NO_TURN_MODEL, NO_TURN_MODEL,
                  np.zeros((1, 0)), 1.0, 0.0, np.zeros((1, 0, 0)))


@numba.njit(cache=True)
def lookahead_positions(gen, P, who, n_frames, first_dt, frame_dt, sigma, net, px, py):  # pragma: no cover
    """Propagate the sample ``P`` (:class:`Sample`) to each frame time; positions into ``px, py (M, K)``."""
    edge, s = P.edge, P.s
    M = edge.shape[1]
    for k in range(n_frames):
        dt = first_dt if k == 0 else frame_dt
        if dt > 0.0:
            ssd = sigma * math.sqrt(dt) if sigma > 0.0 else 0.0
            predict_row(gen, 0, P, who, dt, ssd, net)
        for m in range(M):
            px[m, k], py[m, k] = lut_point(net, edge[0, m], s[0, m])


# ------------------------------------------------------------------------------------ frame sweep
@numba.njit(cache=True)
def sweep_edge(e, d0, s0, w, sums, mode, fr, cam, net, cand):  # pragma: no cover
    """The frames taken while flying edge ``e`` from ``s0`` metres along it, the path having flown ``d0``
    metres before (frame k at path distance ``speed (first_off + k frame_dt)``), given the path's ``sums`` so far
    (W, pnd, score). Updates ``w`` in place (the z = 0 correction) and returns (W, pnd, score, frames): with
    ``mode`` 0 the eig terms are added, 1 the detect terms, 2 nothing (a team mate's looks). ``fr`` are the
    look-ahead's :class:`Frames`, ``cam`` the :class:`SweepCamera`; ``cand`` is scratch of M int64."""
    W, pnd, score = sums
    px, py, n_frames, first_off = fr
    frame_dt, speed, along, across, alpha, beta, vmax = cam
    bbox = net.bbox
    M = w.shape[0]
    L = net.length[e] - s0
    if L <= 0.0:
        return W, pnd, score, 0
    # frames on this stretch: d0 <= speed (first_off + k dt) < d0 + L
    t_a = d0 / speed - first_off
    k0 = 0 if t_a <= 0.0 else int(math.ceil(t_a / frame_dt - 1e-9))
    t_b = (d0 + L) / speed - first_off
    k1 = int(math.ceil(t_b / frame_dt - 1e-9)) - 1  # last k with time < t_b
    if k1 > n_frames - 1:
        k1 = n_frames - 1
    if k0 > k1:
        return W, pnd, score, 0
    # candidates: look-ahead particles that can come within the footprint's reach during these frames
    kmid = (k0 + k1) // 2
    r = math.sqrt(along * along + across * across) + vmax * (max(kmid - k0, k1 - kmid) * frame_dt) + 1e-6
    nc = 0
    for m in range(M):
        if w[m] <= 0.0:
            continue
        gx = max(bbox[e, 0] - px[m, kmid], 0.0, px[m, kmid] - bbox[e, 2])
        gy = max(bbox[e, 1] - py[m, kmid], 0.0, py[m, kmid] - bbox[e, 3])
        if gx * gx + gy * gy <= r * r:
            cand[nc] = m
            nc += 1
    ratio = miss_ratio_nb(alpha, beta)
    hb = entropy_nb(beta)
    ha = entropy_nb(alpha)
    lut_x, lut_y = net.lut_x, net.lut_y
    for k in range(k0, k1 + 1):
        s = s0 + speed * (first_off + k * frame_dt) - d0
        q, t = lut_segment(net, e, s)
        dx = lut_x[q + 1] - lut_x[q]
        dy = lut_y[q + 1] - lut_y[q]
        x = lut_x[q] + t * dx
        y = lut_y[q] + t * dy
        n = math.hypot(dx, dy)
        if n > 0.0:
            c = dx / n
            sn = dy / n
        else:
            c = 1.0
            sn = 0.0
        acc = 0.0
        for j in range(nc):
            m = cand[j]
            ux = px[m, k] - x
            uy = py[m, k] - y
            if abs(ux * c + uy * sn) <= along and abs(-ux * sn + uy * c) <= across:
                acc += w[m]
        if acc <= 0.0 or W <= 0.0:
            continue
        C = min(acc / W, 1.0)
        if mode == 0:
            score += pnd * mi_nb(C, alpha, beta, ha, hb)
        elif mode == 1:
            score += pnd * true_hit_nb(C, beta)
        if mode != 2:
            pnd *= miss_nb(C, alpha, beta)
        for j in range(nc):
            m = cand[j]
            ux = px[m, k] - x
            uy = py[m, k] - y
            if abs(ux * c + uy * sn) <= along and abs(-ux * sn + uy * c) <= across:
                W -= w[m] * (1.0 - ratio)
                w[m] *= ratio
    return W, pnd, score, k1 - k0 + 1


@numba.njit(cache=True)
def sweep_chain(edges, s0, w, W, fr, cam, net, cand):  # pragma: no cover
    """A team mate's looks: its frames along ``edges`` (the first from ``s0``), applied to ``w`` as z = 0."""
    d = 0.0
    speed, frame_dt = cam[1], cam[0]
    for i in range(edges.shape[0]):
        e = edges[i]
        start = s0 if i == 0 else 0.0
        W, _, _, _ = sweep_edge(e, d, start, w, (W, 1.0, 0.0), 2, fr, cam, net, cand)
        d += net.length[e] - start
        if d >= speed * (fr[3] + fr[2] * frame_dt):
            break
    return W


# ------------------------------------------------------------------------------------ path search
@numba.njit(cache=True)
def _level(n, max_edges, M):  # pragma: no cover
    """Arrays of one level of partial paths: junction, edges so far, distance, total weight, P(no detection),
    score, κ count, the path, the sample weights."""
    return (np.empty(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.zeros(n), np.zeros(n), np.ones(n),
            np.zeros(n), np.zeros(n, dtype=np.int64), np.empty((n, max_edges), dtype=np.int64), np.empty((n, M)))


@numba.njit(cache=True)
def search(start, net, kappa, lim, w0, W0, fr, cam, out):  # pragma: no cover
    """Level-by-level expansion of the candidate paths (module docstring, 5); the terminal paths go to
    ``out`` = (paths, lengths, scores, κ counts) (their count is returned). ``lim``: the :class:`SearchLimits`
    (most edges, most distance, most partial paths kept per level, the score's mode)."""
    max_edges, max_dist, beam, mode = lim
    node_out_ptr, node_out, to_node, length = net.node_out_ptr, net.node_out, net.to_node, net.length
    out_path, out_len, out_score, out_nk = out
    M = w0.shape[0]
    deg_max = 1
    for v in range(node_out_ptr.shape[0] - 1):
        deg_max = max(deg_max, node_out_ptr[v + 1] - node_out_ptr[v])
    cap = beam * deg_max
    # the current level (at most ``beam`` partial paths) and the next one (each of them extended)
    c_node, c_len, c_dist, c_W, c_pnd, c_score, c_nk, c_path, c_w = _level(beam, max_edges, M)
    n_node, n_len, n_dist, n_W, n_pnd, n_score, n_nk, n_path, n_w = _level(cap, max_edges, M)
    cand = np.empty(M, dtype=np.int64)
    c_node[0] = start
    c_W[0] = W0
    c_w[0, :] = w0
    n_cur = 1
    n_out = 0
    while n_cur > 0:
        n_next = 0
        for b in range(n_cur):
            v = c_node[b]
            depth = c_len[b]
            extended = False
            for q in range(node_out_ptr[v], node_out_ptr[v + 1]):
                e = node_out[q]
                u = to_node[e]
                seen = False
                if u != start:  # vertices distinct, except a final return to the start
                    for i in range(depth):
                        if to_node[c_path[b, i]] == u:
                            seen = True
                            break
                if seen:
                    continue
                extended = True
                r = n_next
                n_w[r, :] = c_w[b, :]
                W, pnd, score, _ = sweep_edge(e, c_dist[b], 0.0, n_w[r], (c_W[b], c_pnd[b], c_score[b]), mode, fr, cam,
                                              net, cand)
                for i in range(depth):
                    n_path[r, i] = c_path[b, i]
                n_path[r, depth] = e
                n_len[r] = depth + 1
                n_node[r] = u
                n_dist[r] = c_dist[b] + length[e]
                n_W[r] = W
                n_pnd[r] = pnd
                n_score[r] = score
                n_nk[r] = c_nk[b] + (1 if kappa[e] else 0)
                if depth + 1 >= max_edges or n_dist[r] >= max_dist or u == start:
                    for i in range(depth + 1):
                        out_path[n_out, i] = n_path[r, i]
                    out_len[n_out] = depth + 1
                    out_score[n_out] = score
                    out_nk[n_out] = n_nk[r]
                    n_out += 1
                else:
                    n_next += 1
            if not extended and depth > 0:  # a dead end before the horizon: a maximal shorter path
                for i in range(depth):
                    out_path[n_out, i] = c_path[b, i]
                out_len[n_out] = depth
                out_score[n_out] = c_score[b]
                out_nk[n_out] = c_nk[b]
                n_out += 1
        # the next level: all of it, or the beam best partial paths
        if n_next > beam:
            key = np.empty(n_next)
            for r in range(n_next):
                key[r] = -(n_score[r] - KAPPA_PENALTY * n_nk[r])
            keep = np.argsort(key, kind="mergesort")[:beam]
        else:
            keep = np.arange(n_next)
        n_cur = keep.shape[0]
        for j in range(n_cur):
            r = keep[j]
            c_node[j] = n_node[r]
            c_len[j] = n_len[r]
            c_dist[j] = n_dist[r]
            c_W[j] = n_W[r]
            c_pnd[j] = n_pnd[r]
            c_score[j] = n_score[r]
            c_nk[j] = n_nk[r]
            c_path[j, :] = n_path[r, :]
            c_w[j, :] = n_w[r, :]
    return n_out


# ------------------------------------------------------------------------------------- the planner
class Lookahead:
    """The look-ahead of one plan: sample positions ``px, py (M, K)`` at the K frame times, the weights
    ``w (M,)`` after the team mates' planned looks, the total mass ``W`` (the sample's and the mass out of
    reach), and the frame schedule."""

    def __init__(self, px, py, w, W, first_off, frame_dt, n_frames):
        self.px, self.py, self.w, self.W = px, py, w, W
        self.first_off, self.frame_dt, self.n_frames = first_off, frame_dt, n_frames


class EIGPlanner(Planner):
    """Expected information (or first-detection probability) of the frames along the path (module docstring)."""

    uses_belief = True

    @dataclass(frozen=True)
    class Settings:
        """``[planner]`` keys of the eig planner."""

        horizon_s: float = DEFAULT_HORIZON_S  #: seconds of flight a path looks ahead (with horizon_edges: first wins)
        samples: int = DEFAULT_SAMPLES  #: look-ahead particles drawn from the UAV's filter
        beam: int = DEFAULT_BEAM  #: partial paths kept per level (exhaustive below)
        score: str = DEFAULT_SCORE  #: "eig" (expected information of the frames) | "detect" (first detection)

        def problems(self):
            if not (self.horizon_s > 0 and math.isfinite(self.horizon_s)):
                yield "horizon_s", f"must be a positive number of seconds, got {self.horizon_s!r}"
            if self.samples < 1:
                yield "samples", f"must be at least 1, got {self.samples}"
            if self.beam < 1:
                yield "beam", f"must be at least 1, got {self.beam}"
            if self.score not in SCORES:
                yield "score", f"must be one of {', '.join(SCORES)}; got {self.score!r}"

    def __init__(self, ctx: PlannerContext):
        super().__init__(ctx)
        p = ctx.settings if ctx.settings is not None else self.Settings()
        self.mode = SCORES.index(p.score)
        self.horizon_edges = int(ctx.horizon_edges)
        self.horizon_s = float(p.horizon_s)
        self.samples = int(p.samples)
        self.beam = int(p.beam)
        self.coordinate = bool(ctx.coordinate)
        self.speed = float(ctx.speed_mps)
        self.frame_dt = float(ctx.frame_period_s)
        self.n_frames = max(1, int(math.floor(self.horizon_s / self.frame_dt + 1e-9)))
        self.along, self.across = float(ctx.half_along_m), float(ctx.half_across_m)
        self.alpha, self.beta = float(ctx.alpha), float(ctx.beta)
        self.vmax = float(ctx.target_max_speed_mps)
        self.sigma = float(ctx.speed_noise_mps)
        self.camera = SweepCamera(self.frame_dt, self.speed, self.along, self.across, self.alpha, self.beta, self.vmax)
        net = self.net
        self._who = np.empty(self.samples, dtype=np.int64)
        self._max_dist = self.speed * (self.horizon_s + self.frame_dt)
        # how far from the UAV's junction a particle can be and still enter one of its footprints in the horizon
        self._reach = self._max_dist + math.hypot(self.along, self.across) + self.vmax * self.horizon_s + 1.0
        cap = self.beam * (int(np.diff(net.node_out_ptr).max(initial=1)) + 1) * self.horizon_edges + 1
        self._out = (np.empty((cap, self.horizon_edges), dtype=np.int64), np.empty(cap, dtype=np.int64),
                     np.empty(cap), np.empty(cap, dtype=np.int64))
        self.last_candidates: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        global _compiled
        if not _compiled:  # the first eig planner of a process pays the compilation as set-up, not loop time
            compile_kernels(net)
            _compiled = True

    # -------------------------------------------------------------- pieces
    def camera_at(self, alt_m: float) -> SweepCamera:
        """The sweeps' camera with the sensor's rates at height ``alt_m`` (the UAV's now)."""
        sensor = self.ctx.sensor
        if sensor is None:
            return self.camera
        alpha, beta = sensor.rates_at(float(alt_m))
        if (alpha, beta) != (self.camera.alpha, self.camera.beta):
            self.camera = self.camera._replace(alpha=float(alpha), beta=float(beta))
            self.alpha, self.beta = self.camera.alpha, self.camera.beta
        return self.camera

    def lookahead(self, view: PlanView) -> Lookahead:
        """Draw and propagate the look-ahead sample; apply the team mates' planned looks (coordination)."""
        part = view.particles
        if part is None:
            raise ValueError("the 'eig' planner needs the UAV's particles")
        net, K = self.net, self.n_frames
        rng = self.rng
        pw = np.asarray(part.w, dtype=np.float64)
        pe = np.asarray(part.edge)
        team = view.team
        if team is not None and team.mode == "partition":  # the mass outside this UAV's cell, weighted down
            pw = pw * team.edge_weight[pe]
        # only particles on edges within reach can be seen in the horizon: sample among them, keep the rest
        # of the mass as a constant in the normalisation (a stratified sample; exact when they are <= M)
        bb = net.lut_bbox
        x, y = net.node_xy[int(view.node)]
        gx = np.maximum(np.maximum(bb[:, 0] - x, 0.0), x - bb[:, 2])
        gy = np.maximum(np.maximum(bb[:, 1] - y, 0.0), y - bb[:, 3])
        near = np.flatnonzero((gx * gx + gy * gy <= self._reach * self._reach)[pe])
        W = float(pw.sum())
        mass = float(pw[near].sum())
        u0 = float(rng.random())
        if mass <= 0.0:  # nothing within reach: the sample covers every particle (plan() then heads for it)
            near, mass = np.arange(len(pw)), W
        if len(near) <= self.samples:
            idx, w = near, pw[near].copy()
        else:
            idx = near[systematic_sample(pw[near], self.samples, u0)]
            w = np.full(len(idx), mass / len(idx))
        M = len(idx)
        edge = np.ascontiguousarray(pe[idx], dtype=np.int32).reshape(1, M)
        s = np.ascontiguousarray(np.asarray(part.s)[idx], dtype=np.float64).reshape(1, M)
        v = np.ascontiguousarray(np.asarray(part.v)[idx], dtype=np.float64).reshape(1, M)
        first_off = float(view.next_frame_s)
        px = np.empty((M, K))
        py = np.empty((M, K))
        lookahead_positions(rng, make_sample(edge, s, v, self.vmax), self._who, K, first_off, self.frame_dt, self.sigma,
                            net.arrays, px, py)
        if self.coordinate:
            cand = np.empty(M, dtype=np.int64)
            fr = Frames(px, py, K, first_off)
            for j, plan in sorted(view.team_plans.items()):
                edges, s0 = plan.now(view.t, self.speed, net)
                if len(edges):
                    W = sweep_chain(edges, s0, w, W, fr, self.camera, net.arrays, cand)
        return Lookahead(px, py, w, W, first_off, self.frame_dt, K)

    def candidates(self, node: int, la: Lookahead, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                                np.ndarray, np.ndarray]:
        """Every terminal candidate from ``node``: (paths (n, P) padded with -1, lengths, scores, κ counts)."""
        net = self.net
        out_path, out_len, out_score, out_nk = self._out
        lim = SearchLimits(int(self.horizon_edges), float(self._max_dist), int(self.beam), int(self.mode))
        n = search(int(node), net.arrays, np.ascontiguousarray(kappa, dtype=np.bool_), lim, la.w, la.W,
                   Frames(la.px, la.py, la.n_frames, la.first_off), self.camera, self._out)
        paths = out_path[:n].copy()
        for r in range(n):
            paths[r, out_len[r]:] = -1
        return paths, out_len[:n].copy(), out_score[:n].copy(), out_nk[:n].copy()

    # ---------------------------------------------------------------- plan
    def plan(self, view: PlanView) -> np.ndarray:
        self.camera_at(view.xyz[2])  # the sensor's rates where the UAV flies now
        la = self.lookahead(view)
        kappa = view.kappa if self.ctx.collision_radius_m > 0 else np.zeros(self.net.n_edges, dtype=bool)
        paths, lens, scores, nk = self.candidates(view.node, la, kappa)
        self.last_candidates = (paths, lens, scores, nk)
        if len(paths) == 0:
            return np.empty(0, dtype=np.int32)
        fewest = nk == nk.min()
        best = scores[fewest].max()
        if best <= 0.0:  # no candidate sees any look-ahead mass: head for it
            scores = self._towards_mass(paths, lens, la)
            best = scores[fewest].max()
        ties = np.flatnonzero(fewest & (scores >= best - TIE_RTOL * abs(best)))
        r = int(ties[int(self.rng.integers(len(ties)))]) if len(ties) > 1 else int(ties[0])
        return paths[r, :lens[r]].astype(np.int32)

    def _towards_mass(self, paths, lens, la: Lookahead) -> np.ndarray:
        net = self.net
        ends = net.to_node[paths[np.arange(len(paths)), lens - 1]]
        xy = net.node_xy[ends]
        d = np.hypot(xy[:, None, 0] - la.px[None, :, -1], xy[:, None, 1] - la.py[None, :, -1])
        return (np.exp(-d / max(self.speed * self.horizon_s, 1.0)) * la.w[None, :]).sum(axis=1)


def compile_kernels(net: RoadNetwork) -> None:
    """Compile (or load from numba's cache) the look-ahead, sweep and search kernels on tiny inputs."""
    rng = np.random.default_rng(0)
    M = 2
    edge = np.zeros((1, M), dtype=np.int32)
    z = np.zeros((1, M))
    px = np.zeros((M, 1))
    py = np.zeros((M, 1))
    arrays = net.arrays
    lookahead_positions(rng, make_sample(edge, z.copy(), z.copy(), 1.0), np.empty(M, dtype=np.int64), 1, 0.1, 0.25, 1.0,
                        arrays, px, py)
    w = np.full(M, 0.5)
    out = (np.empty((64, 1), dtype=np.int64), np.empty(64, dtype=np.int64), np.empty(64), np.empty(64, dtype=np.int64))
    cam = SweepCamera(0.25, 10.0, 1.0, 1.0, 0.01, 0.05, 1.0)
    fr = Frames(px, py, 1, 0.0)
    search(int(net.from_node[0]), arrays, np.zeros(net.n_edges, dtype=np.bool_), SearchLimits(1, 1.0, 1, 0), w, 1.0, fr,
           cam, out)
    sweep_chain(np.zeros(1, dtype=np.int64), 0.0, w.copy(), 1.0, fr, cam, arrays, np.empty(M, dtype=np.int64))
