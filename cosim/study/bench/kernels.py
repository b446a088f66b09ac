"""The kernels on their own: one filter frame (ours and the plain reference's), one fusion, one plan, one
line of sight (keys ``filter_step_us``, ``reference_filter_step_us``, ``fusion_us``, ``plan_us``, ``los_us``)."""

from __future__ import annotations

import math
import time

import numpy as np

from .context import Bench, median_us, net_altitude


def random_poses(net, U: int, frames: int, seed: int):
    """``frames`` poses of ``U`` UAVs on random junctions with random yaw, and detections (5 % ones)."""
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, net.n_nodes, size=(frames, U))
    yaw = rng.uniform(-math.pi, math.pi, size=(frames, U))
    z = (rng.random((frames, U)) < 0.05).astype(np.int8)
    return net.node_xy[nodes], yaw, z


def bench_filter(b: Bench, name: str, repeats: int, frames: int, warmup: int) -> tuple[float | None, float | None, dict]:
    """µs per UAV of one camera frame: the batched ParticleBank (U = 4, N = 4 000) and, when ``b.reference``
    is set, the plain reference filter on the same frames, one UAV at a time."""
    from cosim.agents.camera import footprint_half_sizes, likelihood_factors
    from cosim.belief.particles import ParticleBank

    net = b.net(name)
    if net is None:
        return None, None, {}
    U, N, dt, vmax = 4, 4000, 0.25, 8.0
    alpha, beta, fov, alt = 0.01, 0.05, (64.0, 50.0), net_altitude(name)
    total = warmup + repeats * frames
    xy, yaw, z = random_poses(net, U, total, 1)
    alts = np.full(U, alt)
    kw = dict(max_speed_mps=vmax, speed_noise_mps=1.0, refresh_prob=0.002, resample_threshold=0.5)

    bank = ParticleBank(net, U, N, rng=np.random.default_rng(7), **kw)

    along, across = footprint_half_sizes(alts, fov)

    def bank_frame(f):  # as the engine's camera frame does it
        return bank.frame(dt, likelihood_factors(z[f], alpha, beta), xy[f], yaw[f], along, across)

    frames_of = [bank_frame]
    refs = []
    if b.reference is not None:
        refs = [b.reference(net, N, rng=np.random.default_rng(100 + i), **kw) for i in range(U)]

        def ref_frame(f):
            return [r.step(dt, int(z[f, i]), xy[f, i], float(yaw[f, i]), alt, alpha=alpha, beta=beta, fov_deg=fov)
                    for i, r in enumerate(refs)]

        frames_of.append(ref_frame)
    out = []
    for frame in frames_of:
        for f in range(warmup):
            frame(f)
        reps = []
        for r in range(repeats):
            t0 = time.perf_counter()
            for f in range(warmup + r * frames, warmup + (r + 1) * frames):
                frame(f)
            reps.append((time.perf_counter() - t0) / (frames * U))
        out.append(median_us(reps))
    info = {"resamples_bank": int(bank.resamples.sum()), "resamples_ref": int(sum(r.resamples for r in refs)),
            "frames": total}
    return out[0], (out[1] if refs else None), info


def bench_fusion(b: Bench, name: str, calls: int) -> float | None:
    """µs of one pairwise fusion: both edge histograms, eq. 27 and the eq. 28 reweighting."""
    from cosim.agents.camera import Cameras, in_footprint
    from cosim.belief.fusion import fuse
    from cosim.belief.particles import ParticleBank

    net = b.net(name)
    if net is None:
        return None
    U, N = 2, 4000
    bank = ParticleBank(net, U, N, max_speed_mps=4.0, refresh_prob=0.002, rng=np.random.default_rng(3))
    cams = Cameras(0.01, 0.05, (64.0, 50.0), np.random.default_rng(0))
    xy, yaw, z = random_poses(net, U, 40, 2)
    for f in range(40):  # two beliefs that differ: each UAV has looked at different places
        bank.predict(0.25)
        inside = in_footprint(bank.positions(), xy[f], yaw[f], np.full(U, net_altitude(name)), (64.0, 50.0))
        bank.update(cams.likelihood(np.zeros(U, dtype=np.int8), inside))
        bank.resample_if_needed()
    state = [a.copy() for a in (bank.edge, bank.s, bank.v, bank.w)]
    samples = []
    for k in range(calls):
        bank.edge[:], bank.s[:], bank.v[:], bank.w[:] = state
        i, j = k % 2, 1 - k % 2
        t0 = time.perf_counter()
        own = bank.histogram_one(i)
        other = bank.histogram_one(j)
        bank.apply_pmf(i, fuse(own, other), own)
        samples.append(time.perf_counter() - t0)
    return median_us(samples[max(1, calls // 10):])


def bench_plan(b: Bench, name: str, calls: int) -> dict | None:
    """µs of one plan call (median over start junctions): ``mi`` at P = 1, 3, 5; ``eig`` alone and with three
    team mates' plans."""
    from cosim.belief.particles import ParticleBank
    from cosim.engine import planner_args
    from cosim.planning import ParticleView, PlanView, TeamPlan, make_planner

    net = b.net(name)
    if net is None:
        return None
    bank = ParticleBank(net, 1, 4000, max_speed_mps=4.0, rng=np.random.default_rng(5))
    for _ in range(8):
        bank.predict(0.25)
    pmf = bank.histogram()[0]
    kappa = np.zeros(net.n_edges, dtype=bool)
    starts = np.flatnonzero(np.diff(net.node_out_ptr) > 0)
    nodes = np.random.default_rng(6).choice(starts, size=calls)
    out = {}

    def timed(fn):
        for v in nodes[: max(1, calls // 10)]:
            fn(int(v))
        samples = []
        for v in nodes:
            t0 = time.perf_counter()
            fn(int(v))
            samples.append(time.perf_counter() - t0)
        return median_us(samples)

    for P in (1, 3, 5):
        pl = make_planner("mi", net, horizon_edges=P, alpha=0.01, beta=0.05, rng=np.random.default_rng(P))
        out[f"P{P}"] = timed(lambda v: pl.path(v, pmf, kappa))
    part = ParticleView(bank.edge[0], bank.s[0], bank.v[0], bank.w[0])
    rng = np.random.default_rng(7)
    mates = {}
    for j in (1, 2, 3):  # three team mates flying 8-edge random walks from random junctions
        v, edges = int(rng.choice(starts)), []
        for _ in range(8):
            outs = net.out_edges(v)
            if len(outs) == 0:
                break
            edges.append(int(rng.choice(outs)))
            v = int(net.to_node[edges[-1]])
        mates[j] = TeamPlan(j, 0.0, np.asarray(edges, dtype=np.int64), 0.0)
    for label, coord in (("eig", False), ("eig_coord", True)):
        sc = b.scenario(name, "A4D100P8", 900.0, ["planner.kind=eig", "planner.horizon_s=20.0", "planner.samples=128",
                                                  f"planner.coordinate={str(coord).lower()}"])
        args = {**planner_args(sc, 0.0), "horizon_edges": 8, "alpha": 0.01, "beta": 0.05}
        pl = make_planner("eig", net, rng=np.random.default_rng(9), uav=0, **args)

        def plan(v, pl=pl, coord=coord):
            view = PlanView(uav=0, t=0.0, node=v, net=net, c_opt=0.481, pmf=pmf, xyz=np.zeros(3), yaw=0.0,
                            team_xyz=np.zeros((4, 3)), known=np.ones(4, dtype=bool), kappa=lambda: kappa,
                            team_paths=dict, particles=lambda: part, team_plans=lambda: mates if coord else {},
                            next_frame_s=0.1)
            pl.plan(view)

        out[label] = timed(plan)
    return out


def bench_los(net, calls: int) -> dict:
    """Median µs of one camera ray, one pair's obstacle term and one footprint's visible road, on random
    positions over the network's buildings (monaco: the default 10 m height)."""
    from cosim.world.buildings import buildings_and_grid, buildings_path, crossing, sight_clear, visible_road

    b, g = buildings_and_grid(buildings_path(net.path), 10.0, net.bbox)
    rng = np.random.default_rng(3)
    x0, y0, x1, y1 = net.bbox
    pts = np.column_stack([rng.uniform(x0, x1, calls), rng.uniform(y0, y1, calls)])
    hidden = b.hidden_edges(net)
    out = {}
    for label, fn in (
            ("sight_ray", lambda p: sight_clear(p[0], p[1], p[0] + 20.0, p[1] + 15.0, 40.0, *g.args())),
            ("radio_pair", lambda p: crossing(p[0], p[1], 40.0, p[0] + 300.0, p[1] + 200.0, 40.0, *g.args())),
            ("visible_road", lambda p: visible_road(p[0], p[1], 40.0, 1.0, 0.0, 18.7, 25.0, hidden, net.arrays,
                                                    g.args()))):
        fn(pts[0])
        samples = []
        for p in pts:
            t0 = time.perf_counter()
            fn(p)
            samples.append(time.perf_counter() - t0)
        out[label] = median_us(samples)
    return out
