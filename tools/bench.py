"""Benchmarks of cosim: filter step, reference filter, fusion, planning, whole trials, sweeps, memory, scale.

    python tools/bench.py [--quick] [--only KEY[,KEY]] [--json PATH]
    python tools/bench.py --compare REV [--rounds 6]    # rtf of commit REV vs this checkout, interleaved

Keys (the JSON has exactly these, nested by net and configuration):

filter_step_us            {net: us}  one UAV's frame (predict + camera update + resampling when due +
                          edge histogram), N = 4000, per UAV when 4 UAVs are stepped together (ParticleBank)
reference_filter_step_us  {net: us}  the same frames with tools/reference_filter.py, one UAV at a time
fusion_us                 {net: us}  one pairwise fusion: both edge histograms + eq. 27 + eq. 28 reweighting
plan_us                   {net: {"P1"|"P3"|"P5": us, "eig"|"eig_coord": us}}  one plan call (median over start
                          junctions): MIPlanner at P = 1, 3, 5; EIGPlanner at horizon_s = 20 s, P = 8, 128
                          look-ahead particles, alone and with 3 team mates' plans (on aguascalientes_downtown too)
rtf                       {net: {config: x}}  simulated time / loop wall time over several seeds, viz off
time_share                {net: {config: {sumo, filters, fusion, planning, other}}}  cProfile of one trial
rtf_rrd                   {net: {config: x}}  as rtf with a Rerun recording (rrd=...)
rrd_mb_per_uav_min        {net: {config: MB}}  .rrd size (10^6 bytes) per UAV per simulated minute
trials_per_min            {net: {config: {...}}}  2-worker sweep (cosim.study.executors.run_local), with start-up
peak_rss_mb               {net: {config: MB}}  one trial in a fresh subprocess (RUSAGE_CHILDREN)
scale                     {net: {config: {...}}}  rtf and wall ms per simulated second per stage on grid30:
                          A4/A20/A50/A100 at D20 hellinger and D100 hellinger_joint, A4 with 20 000 particles
rtf_fusion                {net: {rule: {rtf, vs_hellinger}}}  A4D100P3 with each comms.fusion rule (same seeds)
rtf_planner               {net: {planner: {rtf, vs_mi}}}  A4D100P3 with mi, eig, eig + coordination (same seeds)
rtf_team                  {net: {mode: {rtf, vs_independent}}}  A4D100P3 with each planner.team mode, and with sub-edge
                          bins (comms.bins_m = 25, independent); rows rtf_team_<mode>, rtf_bins_25
rtf_motion                {net: {model: {rtf, vs_random_turns}}}  A4D100P3 with the target on SUMO-routed trips
                          (target.behaviour = "trips") and each filter.motion model (random_turns, turn_model,
                          destinations), beside the paper's random-turns target; rows rtf_motion_<model>
next_hop                  {net: {build_s, load_s, table_mb, destinations, sampled, dest_mb_per_uav}}  the
                          destinations model's next-hop table on aguascalientes_downtown and grid30: built afresh
                          (SUMO's router included), read from its cache, its size, and each filter's destinations
los_us                    {net: {sight_ray, radio_pair, visible_road}: us}  one camera ray (ground to 40 m), one
                          UAV pair's obstacle term, one footprint's visible road length, on monaco's buildings
rtf_canyon                {net: {config: {rtf, vs_plain}}}  A4D100P3 of scenarios/monaco_canyon.toml: plain,
                          occlusion, obstacle radio, both (same seeds)
threads                   {net: {config: {rtf_1, rtf_2, ratio, ratios, rtf_rows, rows_ratio, same}}}  A4D100P3 and
                          A6D100P5 on one and on two threads (COSIM_THREADS): 6 rounds, each seed's trial on one
                          thread, on two (the belief worker) and on two with COSIM_WORKER=0 (the kernels' rows
                          split over the threads) back to back; ratio = median of the rounds' rtf_2 / rtf_1,
                          rows_ratio the same for the split rows; same = every trial's summary (timing aside)
                          agrees; kernel_ratio = the camera-frame kernel alone, 1 vs 2 threads, in the same rounds
users                     {map: {quiet|busy: {rtf_default, rtf_one_thread, ratio, ratios, modes}}}  the paper's
                          A4D100P3 on grid9, aguascalientes_downtown, aguascalientes_centro and monaco as users run
                          it: each trial in a fresh process through the public API (cosim.run_trial, as cosim run),
                          COSIM_THREADS unset (the default) and =1 alternated seed by seed, five seeds; then again
                          beside a busy process (a bounded loop the bench starts and stops), each seed twice per side
                          in A B B A order; rtf = simulated time / loop wall time over the seeds; ratio = the
                          median over the seeds of the seed's default rtf / one-thread rtf (the paired ratio;
                          ratio_of_totals = rtf_default / rtf_one_thread, which the longest trials dominate); modes =
                          where each default trial ran its kernels (cosim.belief.backend.choose_mode: "serial" is
                          the one-thread path); the report's rows rtf_default_<map>, rtf_one_thread_<map>

Configurations ``A{n}D{100 * radius_frac}P{horizon}``; the paper's settings (alpha 0.01, beta 0.05, UAVs
10 m/s, target <= 4 m/s, altitude 40 m) come from ``scenarios/aguascalientes_paper.toml`` when it
exists, else from overrides. Whole trials run with camera on and several fixed seeds (a trial that
captures early contributes its short simulated time; rtf is total simulated time / total loop time).
Missing networks: the Aguascalientes nets are imported with ``cosim.osm`` into the cache when that
module exists; a net that still cannot be had is skipped with a note (null in the JSON).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import math
import os
import platform
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _load_beside(name: str):
    """A module from this script's folder (tools/), without editing sys.path."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # (before it runs: its dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


ReferenceFilter = _load_beside("reference_filter").ReferenceFilter

KEYS = ("filter_step_us", "reference_filter_step_us", "fusion_us", "plan_us", "rtf", "time_share", "rtf_rrd",
        "rrd_mb_per_uav_min", "trials_per_min", "peak_rss_mb", "scale", "rtf_fusion", "rtf_planner", "rtf_team", "rtf_motion",
        "next_hop", "los_us", "rtf_canyon", "threads", "users")
#: the maps of the users' rows (``users``): scenario file and network
USER_MAPS = {"grid9": ("paper_sim_grid9.toml", "grid9"),
             "aguascalientes_downtown": ("aguascalientes_paper.toml", "aguascalientes_downtown"),
             "aguascalientes_centro": ("aguascalientes_paper.toml", "aguascalientes_centro"),
             "monaco": ("aguascalientes_paper.toml", "monaco")}
GROUPS = ("sumo", "filters", "fusion", "planning", "other")
MICRO_NETS = ("lab_grid", "aguascalientes_centro", "aguascalientes_full")
TRIAL_NET = "aguascalientes_centro"
TRIAL_CONFIGS = ("A2D100P3", "A4D100P3", "A6D100P5")
SCALE_NET = "grid30"
FUSION_NET = "aguascalientes_downtown"  # the downtown city: search area + margin
#: scale rows on grid30: A{U}D{radius %}{rule}, and A4 with 20 000 particles
SCALE_ROWS = tuple((f"A{u}D20Hel", f"A{u}D20P3", ["comms.fusion=hellinger"]) for u in (4, 20, 50, 100)) + tuple(
    (f"A{u}D100HelJ", f"A{u}D100P3", ["comms.fusion=hellinger_joint"]) for u in (4, 20, 50, 100)) + (
    ("A4D100Hel N20000", "A4D100P3", ["comms.fusion=hellinger", "filter.particles=20000"]),)
#: the same at the downtown city's E (412 edges), for the growth law in E
SCALE_ROWS_DOWNTOWN = tuple((f"A{u}D100HelJ", f"A{u}D100P3", ["comms.fusion=hellinger_joint"]) for u in (4, 20, 50))
CANYON_NET = "monaco"
CANYON_TOML = ROOT / "scenarios" / "monaco_canyon.toml"
CANYON_CONFIGS = {"plain": [], "occlusion": ["camera.occlusion=true"], "obstacle": ["comms.model=obstacle"],
                  "both": ["camera.occlusion=true", "comms.model=obstacle"]}
PLANNER_CONFIGS = {"mi": [], "eig": ["planner.kind=eig"], "eig_coord": ["planner.kind=eig", "planner.coordinate=true"]}
FUSION_RULES = ("hellinger", "hellinger_joint", "geometric", "measurements", "centralized", "none")
PAPER_TOML = ROOT / "scenarios" / "aguascalientes_paper.toml"
PAPER_OVERRIDES = ["camera.alpha=0.01", "camera.beta=0.05", "agents.speed_mps=10.0", "target.max_speed_mps=4.0",
                   "agents.altitude_m=40.0"]
NOTES: list[str] = []


def note(msg: str) -> None:
    NOTES.append(msg)
    print(f"note: {msg}", file=sys.stderr, flush=True)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ============================================================ networks
_NETS: dict = {}


def get_net(name: str):
    """The RoadNetwork ``name`` (importing the Aguascalientes nets via cosim.osm), or None with a note."""
    if name in _NETS:
        return _NETS[name]
    from cosim.world.cache import network_path, resolve_network
    from cosim.common.errors import UserError
    from cosim.world.network import load_network

    net = None
    path = network_path(name)
    if not path.exists():
        recipe = ROOT / "networks" / f"{name}.toml"
        try:
            import cosim.osm as osm
        except ImportError:
            osm = None
        if osm is not None and recipe.exists() and hasattr(osm, "import_recipe"):
            log(f"importing {name} from {recipe.relative_to(ROOT)} into the cache ...")
            try:
                osm.import_recipe(str(recipe))
            except UserError as exc:
                note(f"{name}: import failed ({exc}); skipped")
    try:
        net = load_network(resolve_network(name))
    except UserError as exc:
        note(f"{name}: not available ({exc}); skipped")
    _NETS[name] = net
    return net


def net_altitude(name: str) -> float:
    return 20.0 if name == "lab_grid" else 40.0


# ============================================================ timing helpers
def median_us(samples_s: list[float]) -> float:
    return statistics.median(samples_s) * 1e6


def _poses(net, U, frames, seed):
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, net.n_nodes, size=(frames, U))
    yaw = rng.uniform(-math.pi, math.pi, size=(frames, U))
    z = (rng.random((frames, U)) < 0.05).astype(np.int8)
    return net.node_xy[nodes], yaw, z


# ============================================================ 1-2. filter step
def bench_filter(name: str, repeats: int, frames: int, warmup: int) -> tuple[float | None, float | None, dict]:
    from cosim.belief.particles import ParticleBank
    from cosim.agents.camera import footprint_half_sizes, likelihood_factors

    net = get_net(name)
    if net is None:
        return None, None, {}
    U, N, dt, vmax = 4, 4000, 0.25, 8.0
    alpha, beta, fov, alt = 0.01, 0.05, (64.0, 50.0), net_altitude(name)
    total = warmup + repeats * frames
    xy, yaw, z = _poses(net, U, total, 1)
    alts = np.full(U, alt)
    kw = dict(max_speed_mps=vmax, speed_noise_mps=1.0, refresh_prob=0.002, resample_threshold=0.5)

    bank = ParticleBank(net, U, N, rng=np.random.default_rng(7), **kw)

    along, across = footprint_half_sizes(alts, fov)

    def bank_frame(f):  # as cosim.engine.Simulation._camera_frame does it
        return bank.frame(dt, likelihood_factors(z[f], alpha, beta), xy[f], yaw[f], along, across)

    refs = [ReferenceFilter(net, N, rng=np.random.default_rng(100 + i), **kw) for i in range(U)]

    def ref_frame(f):
        return [r.step(dt, int(z[f, i]), xy[f, i], float(yaw[f, i]), alt, alpha=alpha, beta=beta, fov_deg=fov)
                for i, r in enumerate(refs)]

    out = []
    for frame in (bank_frame, ref_frame):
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
    return out[0], out[1], info


# ============================================================ 3. fusion
def bench_fusion(name: str, calls: int) -> float | None:
    from cosim.belief.particles import ParticleBank
    from cosim.belief.fusion import fuse
    from cosim.agents.camera import Cameras, in_footprint

    net = get_net(name)
    if net is None:
        return None
    U, N = 2, 4000
    bank = ParticleBank(net, U, N, max_speed_mps=4.0, refresh_prob=0.002, rng=np.random.default_rng(3))
    cams = Cameras(0.01, 0.05, (64.0, 50.0), np.random.default_rng(0))
    xy, yaw, z = _poses(net, U, 40, 2)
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


# ============================================================ 4. planning
def bench_plan(name: str, calls: int) -> dict | None:
    from cosim.belief.particles import ParticleBank
    from cosim.engine import planner_args
    from cosim.planning import ParticleView, PlanView, TeamPlan, make_planner

    net = get_net(name)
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
        sc = scenario(name, "A4D100P8", 900.0, ["planner.kind=eig", "planner.horizon_s=20.0", "planner.samples=128",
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


def rtf_rows(scenarios: dict, ref: str, warmup, seeds, repeats: int, what: str) -> dict:
    """A4D100P3-style rows: rtf of each labelled scenario on the same seeds (median of ``repeats``), and each
    one's ratio to the ``ref`` row as ``vs_<ref>``; ``warmup`` runs first (compilation, SUMO start)."""
    runner().run(warmup, seed=99)
    rows = {}
    for label, sc in scenarios.items():
        log(f"{what}: {label} ({len(seeds)} seeds, max {sc.sim.max_time_s:g} s) ...")
        r = run_trials_median(sc, seeds, repeats=repeats)
        rows[label] = {"rtf": r["rtf"], "captured": r["captured"], "trials": r["trials"]}
    base = rows[ref]["rtf"]
    for label in rows:
        rows[label][f"vs_{ref}"] = rows[label]["rtf"] / base if base else None
    return rows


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
                                                    *g.args()))):
        fn(pts[0])
        samples = []
        for p in pts:
            t0 = time.perf_counter()
            fn(p)
            samples.append(time.perf_counter() - t0)
        out[label] = median_us(samples)
    return out


# ============================================================ scenarios and trials
def parse_config(cfg: str) -> tuple[int, float, int]:
    """``A4D100P3`` -> (4 UAVs, radius_frac 1.0, horizon 3)."""
    a = cfg.index("A"), cfg.index("D"), cfg.index("P")
    return int(cfg[a[0] + 1:a[1]]), int(cfg[a[1] + 1:a[2]]) / 100.0, int(cfg[a[2] + 1:])


def scenario(net_name: str, cfg: str, max_time_s: float, extra: list[str] = ()):
    from cosim.config.scenario import load_scenario

    n, frac, P = parse_config(cfg)
    over = [f"agents.count={n}", f"comms.radius_frac={frac}", f"planner.horizon_edges={P}",
            f"sim.max_time_s={max_time_s}", f'network.name="{net_name}"', *extra]
    if PAPER_TOML.exists():
        return load_scenario(PAPER_TOML, over)
    return load_scenario(None, PAPER_OVERRIDES + over)


_RUNNER = None


def runner():
    global _RUNNER
    if _RUNNER is None:
        from cosim.engine import Runner

        _RUNNER = Runner()
    return _RUNNER


def run_trials(sc, seeds, rrd_dir: str | None = None) -> dict:
    """Run ``sc`` for each seed (one Runner); rtf = total simulated / total loop wall time. Starts with a full
    garbage collection: a one-seed row once took 85-115x instead of 150-180x when the collector's full pass
    over this process's heap (2.3e5 objects after the rtf section, ~90 ms) fell inside it."""
    import gc

    from cosim import run_trial

    gc.collect()

    sim = wall = 0.0
    caps = 0
    rrd_bytes = 0
    uav_min = 0.0
    rtfs = []
    for s in seeds:
        rrd = None if rrd_dir is None else os.path.join(rrd_dir, f"{sc.name}-{s}.rrd")
        summ = run_trial(sc, s, 1000 + s, rrd=rrd, runner=runner())
        if summ["status"] == "failed":
            raise RuntimeError(f"trial failed: {summ.get('error')}")
        tm = summ["timing"]
        sim += summ["sim_time_s"]
        wall += tm["loop_wall_time_s"]
        rtfs.append(tm["real_time_factor"])
        caps += bool(summ["captured"])
        uav_min += sc.agents.count * summ["sim_time_s"] / 60.0
        if rrd is not None:
            rrd_bytes += os.path.getsize(rrd)
            os.unlink(rrd)
    return {"rtf": sim / wall if wall > 0 else None, "sim_s": sim, "wall_s": wall, "captured": caps,
            "trials": len(seeds), "rrd_mb_per_uav_min": (rrd_bytes / 1e6 / uav_min) if rrd_dir and uav_min else None,
            "rtfs": rtfs}


def warm_up(sc) -> None:
    """One short untimed trial of ``sc`` (5 s simulated): its kernels compiled or loaded, SUMO started."""
    import copy

    from cosim import run_trial

    short = copy.deepcopy(sc)
    short.sim.max_time_s = min(5.0, sc.sim.max_time_s)
    run_trial(short, 99, runner=runner())


def run_trials_median(sc, seeds, repeats: int, rrd_dir: str | None = None) -> dict:
    """:func:`run_trials` ``repeats`` times (the same trials, bit for bit) after a warm-up of ``sc``
    (:func:`warm_up`; the first repeat's trials are checked by :func:`check_warm`); rtf is the median repeat's."""
    warm_up(sc)
    runs = [run_trials(sc, seeds, rrd_dir) for _ in range(repeats)]
    check_warm(f"{sc.name} {sc.agents.count} UAVs", [r for run in runs for r in run["rtfs"]])
    runs.sort(key=lambda r: r["rtf"])
    out = dict(runs[len(runs) // 2])
    out["repeats"] = repeats
    out["rtf_all"] = [r["rtf"] for r in runs]
    return out


# ------------------------------------------------------------ profile attribution
#: stage entry points of the engine's loop (cosim/engine/loop.py unless a file is named) -> group
ENGINE = "cosim/engine/loop.py"
STAGES = {("cosim/world/traffic.py", "advance"): "sumo", (ENGINE, "camera_frame"): "filters",
          (ENGINE, "comms"): "fusion", (ENGINE, "plan"): "planning"}


def attribute(stats: pstats.Stats, ticks: int) -> tuple[dict, dict, list]:
    """Shares of the loop's time per stage, from the cumulative times of the stage entry points.

    sumo = ``Traffic.advance`` (cosim.world.traffic + libsumo); filters = ``loop.camera_frame``
    (cosim.belief.particles, cosim.agents.camera); fusion = ``loop.comms`` (cosim.agents.radio, the
    fusion rule, ParticleBank.fuse_inboxes or apply_pmfs); planning = ``loop.plan`` (cosim.planning and the kappa
    mask, RoadNetwork.edges_near); other = the rest of ``loop.advance`` (UAV kinematics in
    cosim.agents.uav, the loop itself). These stages do not nest, so the shares add up to 1 (a timed trial keeps
    the belief kernels on the loop's thread).
    """
    raw = stats.stats
    ct = dict.fromkeys(GROUPS, 0.0)
    loop = sum(v[3] for f, v in raw.items() if f[0].replace("\\", "/").endswith(ENGINE) and f[2] == "advance")
    for f, (cc, nc, tt, cum, callers) in raw.items():
        fn = f[0].replace("\\", "/")
        for (mod, name), g in STAGES.items():
            if fn.endswith(mod) and f[2] == name:
                ct[g] += cum
    ct["other"] = max(0.0, loop - sum(ct[g] for g in GROUPS if g != "other"))
    loop = loop or 1.0
    shares = {g: ct[g] / loop for g in GROUPS}
    per_tick = {g: 1e6 * ct[g] / max(1, ticks) for g in GROUPS}  # profiled us per tick of sim.dt
    total = sum(v[2] for v in raw.values()) or 1.0
    top = sorted(((tt, cum, nc, f) for f, (cc, nc, tt, cum, _) in raw.items()), reverse=True)[:15]
    rows = [{"own_share": tt / total, "cum_share": cum / total, "calls": nc, "func": f"{Path(f[0]).name}:{f[1]}:{f[2]}"}
            for tt, cum, nc, f in top]
    return shares, per_tick, rows


def stage_times(sc, seeds) -> tuple[dict, dict, dict]:
    """Shares of loop time per stage, from the engine's own stage timings (a StageTimes observer).

    Same stages as :func:`attribute`, but without cProfile's per-call overhead (which inflates the
    Python-call-heavy stages, SUMO's pose queries and UAV kinematics, several-fold); UAV flight is in
    "other", as in :func:`attribute`. Returns shares, wall us per tick of sim.dt, and the totals.
    """
    from cosim import run_trial
    from cosim.engine import StageTimes

    timer = StageTimes()
    ticks = 0
    sim = loop = 0.0
    for s in seeds:
        summ = run_trial(sc, s, 1000 + s, observers=[timer], runner=runner())
        ticks += summ["steps"]
        sim += summ["sim_time_s"]
        loop += summ["timing"]["loop_wall_time_s"]
    acc = {g: timer.seconds.get(g, 0.0) for g in GROUPS}
    acc["other"] = max(0.0, loop - sum(acc[g] for g in GROUPS if g != "other"))
    loop = loop or 1.0
    return ({g: acc[g] / loop for g in GROUPS}, {g: 1e6 * acc[g] / max(1, ticks) for g in GROUPS},
            {"ticks": ticks, "sim_s": sim, "loop_s": loop, "flight_s": timer.seconds["flight"]})


def profile_trial(sc, seeds) -> tuple[dict, dict, list]:
    """cProfile over the trials of ``seeds`` (the same seeds as the rtf runs), attributed by stage."""
    prof = cProfile.Profile()
    ticks = 0
    for s in seeds:
        prof.enable()
        summ = runner().run(sc, s, 1000 + s)
        prof.disable()
        ticks += summ["steps"]
    return attribute(pstats.Stats(prof), ticks)


# ============================================================ 7. sweep
# ============================================================ users' paths
_USER_CHILD = r"""
import json, sys
import cosim
a = json.loads(sys.argv[1])
sc = cosim.load_scenario(a["path"], a["over"])
with cosim.Simulation(sc, seed=a["seed"], agent_seed=1000 + a["seed"]) as sim:
    s = sim.run()
    mode = sim.parts.backend.mode
    switches = sim.parts.backend.switches
print(json.dumps({"sim_s": s["sim_time_s"], "wall_s": s["timing"]["loop_wall_time_s"], "status": s["status"],
                  "mode": mode, "switches": switches, "rtf": s["timing"]["real_time_factor"]}))
"""

_BUSY = "import time\nt = time.monotonic()\nwhile time.monotonic() - t < {limit}:\n    pass\n"


def _user_trial(path: Path, over: list[str], seed: int, threads: str | None) -> dict:
    """One trial in a fresh process, through the public API, with ``COSIM_THREADS`` unset (None) or set."""
    env = dict(os.environ)
    env.pop("COSIM_THREADS", None)
    env.pop("COSIM_WORKER", None)
    if threads is not None:
        env["COSIM_THREADS"] = threads
    arg = json.dumps({"path": str(path), "over": over, "seed": seed})
    out = subprocess.run([sys.executable, "-c", _USER_CHILD, arg], capture_output=True, text=True, env=env,
                         timeout=900)
    if out.returncode != 0:
        raise RuntimeError(f"user trial failed: {out.stderr[-2000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if r["status"] == "failed":
        raise RuntimeError(f"user trial failed ({path.name}, {over}, seed {seed})")
    return r


def check_warm(label: str, rtfs: list[float]) -> None:
    """Fail loudly when the first timed trial of a row ran more than 3x slower than the rest's median: it timed
    a compilation (or a cold cache), not the trial."""
    if len(rtfs) >= 3:
        rest = statistics.median(rtfs[1:])
        if rtfs[0] * 3.0 < rest:
            raise RuntimeError(f"{label}: the first timed trial ran at {rtfs[0]:.0f}x, the rest at {rest:.0f}x "
                               "(median): it timed a compile or a cold start, not the trial (warm up first)")


def bench_users(T: float, seeds: list[int], busy: bool = True) -> dict:
    """The users' rows (module docstring, ``users``): per map, quiet and beside a busy process."""
    out: dict = {}
    for name, (toml, net_name) in USER_MAPS.items():
        if get_net(net_name) is None:
            out[name] = None
            continue
        path = ROOT / "scenarios" / toml
        over = [f'network.name="{net_name}"', f"sim.max_time_s={T}", "agents.count=4", "comms.radius_frac=1.0",
                "planner.horizon_edges=3"]
        out[name] = {}
        for phase in ("quiet", "busy") if busy else ("quiet",):
            proc = None
            if phase == "busy":  # one core taken by a bounded loop, stopped in any case
                proc = subprocess.Popen([sys.executable, "-c", _BUSY.format(limit=1800)])
            try:
                for th in (None, "1"):  # warm-up: the kernels of both thread counts compiled or loaded
                    _user_trial(path, over[:1] + ["sim.max_time_s=5"] + over[2:], 99, th)
                rows = {"default": [], "one": []}
                for k, seed in enumerate(seeds):
                    log(f"users {name} ({phase}) seed {seed} ...")
                    order = ("default", "one") if k % 2 == 0 else ("one", "default")
                    if phase == "busy":  # A B B A: the busy machine's drift within a seed cancels
                        order = order + order[::-1]
                    for side in order:
                        rows[side].append(_user_trial(path, over, seed, None if side == "default" else "1"))
            finally:
                if proc is not None:
                    proc.kill()
                    proc.wait()
            for side, rs in rows.items():
                check_warm(f"users {name} {phase} {side}", [r["rtf"] for r in rs])
            rtf = {side: sum(r["sim_s"] for r in rs) / sum(r["wall_s"] for r in rs) for side, rs in rows.items()}
            per = len(rows["default"]) // len(seeds)  # runs per seed and side
            ratios = [sum(d["rtf"] for d in rows["default"][k * per:(k + 1) * per]) /
                      sum(o["rtf"] for o in rows["one"][k * per:(k + 1) * per]) for k in range(len(seeds))]
            out[name][phase] = {"rtf_default": rtf["default"], "rtf_one_thread": rtf["one"],
                                "ratio": statistics.median(ratios), "ratios": ratios,
                                "ratio_of_totals": rtf["default"] / rtf["one"],
                                "modes": [r["mode"] for r in rows["default"]],
                                "switches": [r["switches"] for r in rows["default"]]}
    return out


def bench_threads(T: float, seeds, rounds: int) -> dict:
    """rtf on one thread and on two (``COSIM_THREADS``) for A4D100P3 and A6D100P5: in each round every seed's
    trial runs on one thread and on two, back to back (which goes first alternates by round), so a slow spell
    of this shared machine hits both alike; a round's ratio is its loop time on one thread over that on two."""
    from cosim import run_trial

    old = os.environ.get("COSIM_THREADS")
    out = {}
    try:
        for cfg in ("A4D100P3", "A6D100P5"):
            sc = scenario(TRIAL_NET, cfg, T)
            for n in ("1", "2"):  # warm both kernel sets
                os.environ["COSIM_THREADS"] = n
                runner().run(scenario(TRIAL_NET, cfg, 5.0), seed=99)
            frame_kernel = _frame_kernel_timer(cfg, T)
            r1, r2, rr, same, kr = [], [], [], True, []
            for k in range(rounds):
                log(f"threads {cfg} on {TRIAL_NET}, round {k + 1}/{rounds} ...")
                kt = {n: frame_kernel(n) for n in ((1, 2) if k % 2 == 0 else (2, 1))}
                kr.append(kt[1] / kt[2])
                wall = {"1": 0.0, "2": 0.0, "rows": 0.0}
                sim = 0.0
                for s in seeds:
                    got = {}
                    for n in (("1", "2", "rows") if k % 2 == 0 else ("rows", "2", "1")):
                        os.environ["COSIM_THREADS"] = "1" if n == "1" else "2"
                        os.environ["COSIM_WORKER"] = "0" if n == "rows" else "1"
                        summ = run_trial(sc, s, 1000 + s, runner=runner())
                        if summ["status"] == "failed":
                            raise RuntimeError(f"trial failed: {summ.get('error')}")
                        wall[n] += summ["timing"]["loop_wall_time_s"]
                        got[n] = {key: v for key, v in summ.items() if key != "timing"}
                    same &= got["1"] == got["2"] == got["rows"]
                    sim += got["1"]["sim_time_s"]
                r1.append(sim / wall["1"])
                r2.append(sim / wall["2"])
                rr.append(sim / wall["rows"])
            ratios = [b / a for a, b in zip(r1, r2)]
            rows = [b / a for a, b in zip(r1, rr)]
            out[cfg] = {"rtf_1": statistics.median(r1), "rtf_2": statistics.median(r2),
                        "ratio": statistics.median(ratios), "ratios": ratios, "same": same,
                        "rtf_rows": statistics.median(rr), "rows_ratio": statistics.median(rows), "rows_ratios": rows,
                        "kernel_ratio": statistics.median(kr), "kernel_ratios": kr}
    finally:
        os.environ.pop("COSIM_WORKER", None)
        if old is None:
            os.environ.pop("COSIM_THREADS", None)
        else:
            os.environ["COSIM_THREADS"] = old
    return out


def _frame_kernel_timer(cfg: str, T: float):
    """A function n -> us per call of the camera-frame kernel alone on n threads, on the filters of a
    ``cfg`` trial at its last frame (10 s in, or its capture): what this machine gives two threads at that
    moment, without SUMO, Python or the other stages."""
    import numba

    from cosim.engine import Observer

    class Grab(Observer):  # the filters and the UAVs' poses at the trial's last camera frame
        def on_camera(self, sim, frame):
            bank = sim.parts.backend.bank
            self.bank, self.xy, self.yaw = bank, np.ascontiguousarray(frame.xy), frame.yaw.copy()
            self.saved = [np.copy(a) for a in (bank.edge, bank.s, bank.v, bank.w)]

    grab = Grab()
    runner().run(scenario(TRIAL_NET, cfg, 10.0), seed=3, agent_seed=1003, observers=[grab])
    bank, saved, U = grab.bank, grab.saved, grab.bank.U
    lk = (np.full(U, 0.05), np.full(U, 0.99))  # z = 0 everywhere

    def timer(n: int) -> float:
        old = numba.get_num_threads()
        numba.set_num_threads(n)
        try:
            frame = lambda: bank.frame(0.25, lk, grab.xy, grab.yaw, 18.6, 25.0, parallel=n > 1)  # noqa: E731
            frame()
            t0 = time.perf_counter()
            for _ in range(100):
                frame()
            return 1e6 * (time.perf_counter() - t0) / 100
        finally:
            numba.set_num_threads(old)
            for a, b in zip((bank.edge, bank.s, bank.v, bank.w), saved):  # the same particles every time
                a[:] = b

    return timer


def bench_sweep(sc, trials: int, workers: int = 2) -> dict:
    tasks = [{"config": sc.name, "trial": k, "master_seed": 0, "world_seed": k, "agent_seed": 1000 + k,
              "scenario": sc, "trial_timeout_s": None} for k in range(trials)]
    recs = []
    try:
        from cosim.study.executors import run_local
        how = "cosim.study.executors.run_local"
    except ImportError:
        run_local = None
        how = "ProcessPoolExecutor (cosim.sweep absent)"
    t0 = time.perf_counter()
    if run_local is not None:
        run_local(iter(tasks), recs.append, workers=workers)
    else:  # pragma: no cover - fallback while cosim.sweep does not exist
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            recs = list(ex.map(_pool_task, tasks))
    wall = time.perf_counter() - t0
    summ = [r["summary"] for r in recs if r.get("summary")]
    fails = sum(r.get("status") == "failed" for r in recs)
    starts = [s["timing"]["startup_s"] for s in summ if s["timing"].get("startup_s") is not None]
    by_worker: dict = {}
    for r in recs:
        if r.get("summary"):
            by_worker.setdefault(r.get("worker"), []).append(r["summary"]["timing"]["startup_s"])
    later = [x for v in by_worker.values() for x in v[1:]]  # a worker's first trial loads net + SUMO
    sim = [s["sim_time_s"] for s in summ]
    tpm = len(recs) / wall * 60.0
    return {"trials_per_min": tpm, "trials": len(recs), "failed": fails, "workers": workers, "runner": how,
            "wall_s": wall, "mean_sim_time_s": statistics.fmean(sim) if sim else None,
            "startup_s_median": statistics.median(later or starts) if starts else None,
            "startup_s_max_warm": max(later) if later else None,
            "startup_s_first": max(v[0] for v in by_worker.values()) if by_worker else None,
            "minutes_for_3600": 3600 / tpm}


def _pool_task(task):  # pragma: no cover - only for the fallback
    from cosim.study.executors import run_task

    return run_task(task)


# ============================================================ 8. peak RSS
_CHILD = """
import json, sys
from cosim.config.scenario import load_scenario
from cosim.engine import Runner
a = json.loads(sys.argv[1])
sc = load_scenario(a["path"], a["over"])
with Runner() as r:
    s = r.run(sc, seed=a["seed"], agent_seed=1000 + a["seed"])
print(s["status"], s["sim_time_s"])
"""
_WRAP = """
import resource, subprocess, sys
subprocess.run([sys.executable, "-c", sys.argv[1], sys.argv[2]], check=True, stdout=subprocess.DEVNULL)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def bench_rss(net_name: str, cfg: str, max_time_s: float) -> float:
    n, frac, P = parse_config(cfg)
    over = [f"agents.count={n}", f"comms.radius_frac={frac}", f"planner.horizon_edges={P}",
            f"sim.max_time_s={max_time_s}", f'network.name="{net_name}"']
    path = str(PAPER_TOML) if PAPER_TOML.exists() else None
    if path is None:
        over = PAPER_OVERRIDES + over
    arg = json.dumps({"path": path, "over": over, "seed": 0})
    out = subprocess.run([sys.executable, "-c", _WRAP, _CHILD, arg], check=True, capture_output=True, text=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0  # ru_maxrss is KiB on Linux


# ============================================================ main
def machine() -> dict:
    info = {"python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in lscpu.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "L2 cache", "L3 cache"):
                info[k.strip()] = v.strip()
    except OSError:
        pass
    try:
        import numba

        info["numba"] = numba.__version__
    except ImportError:
        pass
    from cosim.engine import versions

    info.update(versions())
    return info


def fmt(v, unit=""):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return (f"{v:,.0f}" if abs(v) >= 100 else f"{v:,.2f}") + unit
    return str(v) + unit


# ============================================================ old commit vs this checkout
_COMPARE_CHILD = r"""
import json, sys, time
try:  # this checkout's engine, or the first API (cosim.sim.TrialRunner) of an older commit
    from cosim.engine import Runner
    from cosim.config.scenario import load_scenario
except ImportError:
    from cosim.sim import TrialRunner as Runner
    from cosim.scenario import load_scenario
a = json.loads(sys.argv[1])
out = {}
with Runner() as r:
    r.run(load_scenario(a["path"], a["over"][a["cfgs"][0]][:-1] + ["sim.max_time_s=5"]), seed=99)  # warm-up
    for cfg in a["cfgs"]:
        sc = load_scenario(a["path"], a["over"][cfg])
        sim = wall = 0.0
        for s in a["seeds"]:
            summ = r.run(sc, seed=s, agent_seed=1000 + s)
            sim += summ["sim_time_s"]
            wall += summ["timing"]["loop_wall_time_s"]
        out[cfg] = sim / wall
print(json.dumps(out))
"""


def compare_commits(rev: str, rounds: int, seeds: list[int], max_time_s: float) -> dict:
    """rtf of ``rev`` and of this checkout on the same trials, alternating old/new for ``rounds`` rounds in
    fresh subprocesses (the machine's speed drifts by +-25 %, so only ratios within a round are compared)."""
    import shutil

    wt = Path(tempfile.mkdtemp(prefix="cosim-bench-old-"))
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt / "old"), rev], check=True,
                   capture_output=True)
    try:
        over = {}
        for cfg in TRIAL_CONFIGS:
            n, frac, P = parse_config(cfg)
            over[cfg] = [f"agents.count={n}", f"comms.radius_frac={frac}", f"planner.horizon_edges={P}",
                         f'network.name="{TRIAL_NET}"', f"sim.max_time_s={max_time_s}"]
        arg = json.dumps({"path": str(PAPER_TOML), "over": over, "cfgs": list(TRIAL_CONFIGS), "seeds": seeds})
        runs: dict = {"old": [], "new": []}
        for k in range(rounds):
            for side in (("old", "new") if k % 2 == 0 else ("new", "old")):
                src = wt / "old" if side == "old" else ROOT
                env = dict(os.environ, PYTHONPATH=str(src))
                log(f"compare round {k + 1}/{rounds}: {side} ...")
                out = subprocess.run([sys.executable, "-c", _COMPARE_CHILD, arg], check=True, capture_output=True,
                                     text=True, cwd=str(src), env=env)
                runs[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
        ratios = {cfg: sorted(n[cfg] / o[cfg] for o, n in zip(runs["old"], runs["new"])) for cfg in TRIAL_CONFIGS}
        return {"rev": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True,
                                      text=True).stdout.strip(), "rounds": rounds, "seeds": seeds,
                "max_time_s": max_time_s, "rtf_old": runs["old"], "rtf_new": runs["new"],
                "new_over_old": ratios, "new_over_old_median": {c: statistics.median(v) for c, v in ratios.items()}}
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt / "old")], capture_output=True)
        shutil.rmtree(wt, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--compare", metavar="REV", help="only: rtf of commit REV vs this checkout, interleaved")
    ap.add_argument("--rounds", type=int, default=6, help="with --compare: old/new pairs (default 6)")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, shorter trials (a smoke run)")
    ap.add_argument("--only", help="comma-separated keys: " + ",".join(KEYS))
    ap.add_argument("--json", help="write the figures here (atomically)")
    args = ap.parse_args(argv)
    if args.compare:
        if get_net(TRIAL_NET) is None:
            ap.error(f"--compare needs the {TRIAL_NET} network")
        out = compare_commits(args.compare, args.rounds, list(range(2 if args.quick else 5)),
                              30.0 if args.quick else 120.0)
        for cfg, v in out["new_over_old"].items():
            print(f"rtf new/old {cfg}: median {statistics.median(v):.3f} (rounds: {', '.join(f'{x:.3f}' for x in v)})")
        print(json.dumps(out, indent=1))
        if args.json:
            from cosim.common.atomic import write_text

            write_text(args.json, json.dumps(out, indent=1) + "\n")
        return 0
    only = set(KEYS) if not args.only else {k.strip() for k in args.only.split(",") if k.strip()}
    unknown = only - set(KEYS)
    if unknown:
        ap.error(f"unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(KEYS)}")
    q = args.quick
    res: dict = {}
    extra: dict = {"filter_info": {}, "top": {}, "trials": {}, "per_tick": {}}
    T = 30.0 if q else 120.0  # sim.max_time_s of whole trials
    seeds = list(range(2 if q else 5))
    t_all = time.perf_counter()

    if only & {"filter_step_us", "reference_filter_step_us"}:
        res["filter_step_us"], res["reference_filter_step_us"] = {}, {}
        for name in MICRO_NETS:
            log(f"filter step on {name} ...")
            a, b, info = bench_filter(name, repeats=3 if q else 7, frames=10 if q else 40, warmup=5 if q else 20)
            res["filter_step_us"][name], res["reference_filter_step_us"][name] = a, b
            extra["filter_info"][name] = info
    if "fusion_us" in only:
        res["fusion_us"] = {}
        for name in MICRO_NETS:
            log(f"fusion on {name} ...")
            res["fusion_us"][name] = bench_fusion(name, calls=30 if q else 200)
    if "plan_us" in only:
        res["plan_us"] = {}
        for name in MICRO_NETS + (FUSION_NET,):
            log(f"planning on {name} ...")
            res["plan_us"][name] = bench_plan(name, calls=30 if q else 200)

    trial_net = get_net(TRIAL_NET) if only & {"rtf", "time_share", "rtf_rrd", "rrd_mb_per_uav_min",
                                               "trials_per_min", "peak_rss_mb"} else None
    if only & {"rtf", "time_share", "rtf_rrd", "rrd_mb_per_uav_min", "trials_per_min", "peak_rss_mb"} \
            and trial_net is None:
        note(f"{TRIAL_NET} is not available: whole-trial figures skipped")
    if trial_net is not None:
        # warm-up: network load, SUMO start, any JIT compilation
        runner().run(scenario(TRIAL_NET, "A2D100P3", 5.0), seed=99)
        if "rtf" in only:
            res["rtf"] = {TRIAL_NET: {}}
            for cfg in TRIAL_CONFIGS:
                log(f"rtf {cfg} on {TRIAL_NET} ({len(seeds)} seeds, max {T:g} s) ...")
                r = run_trials_median(scenario(TRIAL_NET, cfg, T), seeds, repeats=1 if q else 5)
                res["rtf"][TRIAL_NET][cfg] = r["rtf"]
                extra["trials"][f"rtf {cfg}"] = r
        if "time_share" in only:
            res["time_share"] = {TRIAL_NET: {}}
            for cfg in TRIAL_CONFIGS:
                log(f"profile {cfg} on {TRIAL_NET} ...")
                share, per_tick, _ = stage_times(scenario(TRIAL_NET, cfg, T), seeds)
                res["time_share"][TRIAL_NET][cfg] = share
                extra["per_tick"][f"{TRIAL_NET} {cfg}"] = per_tick
                _, _, top = profile_trial(scenario(TRIAL_NET, cfg, T), seeds)
                extra["top"][f"{TRIAL_NET} {cfg}"] = top
        if only & {"rtf_rrd", "rrd_mb_per_uav_min"}:
            res["rtf_rrd"], res["rrd_mb_per_uav_min"] = {TRIAL_NET: {}}, {TRIAL_NET: {}}
            with tempfile.TemporaryDirectory(prefix="cosim-bench-") as d:
                for cfg in TRIAL_CONFIGS:
                    log(f"rtf with --rrd {cfg} on {TRIAL_NET} ...")
                    r = run_trials_median(scenario(TRIAL_NET, cfg, T), seeds[:1] if q else seeds[:3],
                                          repeats=1 if q else 5, rrd_dir=d)
                    res["rtf_rrd"][TRIAL_NET][cfg] = r["rtf"]
                    res["rrd_mb_per_uav_min"][TRIAL_NET][cfg] = r["rrd_mb_per_uav_min"]
                    extra["trials"][f"rrd {cfg}"] = r
        if "trials_per_min" in only:
            log(f"2-worker sweep of A4D100P3 on {TRIAL_NET} ...")
            res["trials_per_min"] = {TRIAL_NET: {"A4D100P3": bench_sweep(scenario(TRIAL_NET, "A4D100P3", T),
                                                                         trials=6 if q else 20)}}
        if "peak_rss_mb" in only:
            res["peak_rss_mb"] = {TRIAL_NET: {}}
            for cfg in ("A4D100P3", "A6D100P5"):
                log(f"peak RSS {cfg} on {TRIAL_NET} ...")
                res["peak_rss_mb"][TRIAL_NET][cfg] = bench_rss(TRIAL_NET, cfg, T)
    if "scale" in only:
        res["scale"] = {}
        Ts = 10.0 if q else 30.0
        for net_name, rows_spec in ((SCALE_NET, SCALE_ROWS), (FUSION_NET, SCALE_ROWS_DOWNTOWN)):
            net = get_net(net_name)
            if net is None:
                res["scale"][net_name] = None
                continue
            res["scale"][net_name] = {}
            runner().run(scenario(net_name, "A2D100P3", 2.0), seed=99)
            base = None
            for label, cfg, extra_over in rows_spec:
                log(f"scale {label} on {net_name} (max {Ts:g} s) ...")
                sc = scenario(net_name, cfg, Ts, extra_over)
                r = run_trials(sc, [0])
                share, per_tick, _ = stage_times(sc, [0])
                extra["per_tick"][f"{net_name} {label}"] = per_tick
                ms = {g: share[g] * 1000.0 / r["rtf"] for g in GROUPS}  # wall ms per simulated second
                row = {"rtf": r["rtf"], "edges": net.n_edges, "uavs": sc.agents.count,
                       "particles": sc.filter.particles, "wall_ms_per_sim_s": ms, "time_share": share}
                if base is None:
                    base = ms
                else:
                    row["growth_vs_first"] = {g: (ms[g] / base[g]) if base[g] > 0 else None for g in GROUPS}
                res["scale"][net_name][label] = row

    if "rtf_fusion" in only:
        net = get_net(FUSION_NET)
        res["rtf_fusion"] = {FUSION_NET: None if net is None else rtf_rows(
            {rule: scenario(FUSION_NET, "A4D100P3", T, [f"comms.fusion={rule}"]) for rule in FUSION_RULES},
            "hellinger", scenario(FUSION_NET, "A2D100P3", 5.0), seeds, 1 if q else 3, f"rtf_fusion on {FUSION_NET}")}

    if "rtf_planner" in only:
        net = get_net(FUSION_NET)
        res["rtf_planner"] = {FUSION_NET: None if net is None else rtf_rows(
            {label: scenario(FUSION_NET, "A4D100P3", T, over) for label, over in PLANNER_CONFIGS.items()},
            "mi", scenario(FUSION_NET, "A2D100P3", 5.0, ["planner.kind=eig"]), seeds, 1 if q else 3,
            f"rtf_planner on {FUSION_NET}")}

    if "rtf_team" in only:
        net = get_net(FUSION_NET)
        cfgs = {mode: [f"planner.team={mode}"] for mode in ("independent", "sequential", "partition")}
        cfgs["bins_25"] = ["comms.bins_m=25"]
        res["rtf_team"] = {FUSION_NET: None if net is None else rtf_rows(
            {label: scenario(FUSION_NET, "A4D100P3", T, over) for label, over in cfgs.items()},
            "independent", scenario(FUSION_NET, "A2D100P3", 5.0, ["planner.team=partition", "comms.bins_m=25"]),
            seeds, 1 if q else 3, f"rtf_team on {FUSION_NET}")}

    if "rtf_motion" in only:
        net = get_net(FUSION_NET)
        cfgs = {"random_turns": [], "trips_random_turns": ['target.behaviour="trips"'],
                "trips_turn_model": ['target.behaviour="trips"', 'filter.motion="turn_model"'],
                "trips_destinations": ['target.behaviour="trips"', 'filter.motion="destinations"']}
        res["rtf_motion"] = {FUSION_NET: None if net is None else rtf_rows(
            {label: scenario(FUSION_NET, "A4D100P3", T, over) for label, over in cfgs.items()},
            "random_turns", scenario(FUSION_NET, "A2D100P3", 5.0, cfgs["trips_destinations"]),
            seeds, 1 if q else 3, f"rtf_motion on {FUSION_NET}")}

    if "next_hop" in only:
        from cosim.world.routes import destinations

        res["next_hop"] = {}
        for name in (FUSION_NET, "grid30"):
            net = get_net(name)
            if net is None:
                res["next_hop"][name] = None
                continue
            t0 = time.perf_counter()
            tbl = destinations(net, cache=False)  # afresh: what a first trial on a new network waits for
            build = time.perf_counter() - t0
            destinations(net)  # (into the cache, if it is not there)
            t0 = time.perf_counter()
            destinations(net)
            load = time.perf_counter() - t0
            res["next_hop"][name] = {"build_s": build, "load_s": load, "table_mb": tbl.next_edge.nbytes / 1e6,
                                     "destinations": int(len(tbl.dest)), "sampled": bool(tbl.sampled),
                                     "edges": int(net.n_edges), "dest_mb_per_uav": 4 * 4000 / 1e6}
            print(f"next_hop {name}: built in {build:.2f} s, read in {load:.3f} s, {tbl.next_edge.nbytes / 1e6:.2f} MB "
                  f"({net.n_edges} edges x {len(tbl.dest)} destinations)", file=sys.stderr, flush=True)

    if only & {"los_us", "rtf_canyon"}:
        net = get_net(CANYON_NET)
        if net is None:
            res.update({k: {CANYON_NET: None} for k in ("los_us", "rtf_canyon") if k in only})
        else:
            if "los_us" in only:
                log(f"line of sight on {CANYON_NET} ...")
                res["los_us"] = {CANYON_NET: bench_los(net, calls=300 if q else 3000)}
            if "rtf_canyon" in only:
                from cosim.config.scenario import load_scenario

                res["rtf_canyon"] = {CANYON_NET: rtf_rows(
                    {label: load_scenario(CANYON_TOML, [f"sim.max_time_s={T}", *over])
                     for label, over in CANYON_CONFIGS.items()}, "plain",
                    load_scenario(CANYON_TOML, ["sim.max_time_s=5", *CANYON_CONFIGS["both"]]), seeds, 1 if q else 3,
                    f"rtf_canyon on {CANYON_NET}")}

    if "threads" in only:
        net = get_net(TRIAL_NET)
        res["threads"] = {TRIAL_NET: None if net is None else bench_threads(T, seeds, rounds=1 if q else 6)}

    if "users" in only:
        res["users"] = bench_users(T, seeds, busy=not q)

    out = {k: res[k] for k in KEYS if k in res}
    report(out, extra)
    wall = time.perf_counter() - t_all
    log(f"total bench time {wall:.0f} s")
    if args.json:
        from cosim.common.atomic import write_text

        write_text(args.json, json.dumps(out, indent=2, allow_nan=False) + "\n", key="--json")
        log(f"wrote {args.json}")
    return 0


def report(out: dict, extra: dict) -> None:
    print("machine: " + ", ".join(f"{k} {v}" for k, v in machine().items()))
    rows = []
    fs, rf = out.get("filter_step_us", {}), out.get("reference_filter_step_us", {})
    for net in fs:
        ratio = (rf[net] / fs[net]) if fs.get(net) and rf.get(net) else None
        rows.append(("filter_step_us", net, fmt(fs[net], " us"), ""))
        rows.append(("reference_filter_step_us", net, fmt(rf.get(net), " us"),
                     f"ratio {fmt(ratio)} (target >= 5): {'met' if ratio and ratio >= 5 else 'NOT met'}"))
    for net, v in out.get("fusion_us", {}).items():
        rows.append(("fusion_us", net, fmt(v, " us"), ""))
    for net, v in out.get("plan_us", {}).items():
        rows.append(("plan_us", net, "n/a" if v is None else "  ".join(f"{k} {fmt(x, ' us')}" for k, x in v.items()),
                     ""))
    targets = {"A4D100P3": 1000.0, "A6D100P5": 300.0}
    for net, d in out.get("rtf", {}).items():
        for cfg, v in d.items():
            t = targets.get(cfg)
            rows.append(("rtf", f"{net} {cfg}", fmt(v, "x"),
                         "" if t is None else f"target >= {t:g}: {'met' if v and v >= t else 'NOT met'}"))
    for net, d in out.get("time_share", {}).items():
        for cfg, sh in d.items():
            rows.append(("time_share", f"{net} {cfg}", " ".join(f"{g} {100 * sh[g]:.0f}%" for g in GROUPS), ""))
    for net, d in out.get("rtf_rrd", {}).items():
        for cfg, v in d.items():
            base = out.get("rtf", {}).get(net, {}).get(cfg)
            rel = (v / base) if v and base else None
            rows.append(("rtf_rrd", f"{net} {cfg}", fmt(v, "x"),
                         f"{fmt(rel)} x rtf (target >= 0.3): {'met' if rel and rel >= 0.3 else 'NOT met / n/a'}"))
    for net, d in out.get("rrd_mb_per_uav_min", {}).items():
        for cfg, v in d.items():
            rows.append(("rrd_mb_per_uav_min", f"{net} {cfg}", fmt(v, " MB"),
                         f"target <= 2: {'met' if v is not None and v <= 2 else 'NOT met'}"))
    for net, d in out.get("trials_per_min", {}).items():
        for cfg, v in d.items():
            rows.append(("trials_per_min", f"{net} {cfg}", fmt(v["trials_per_min"]),
                         f"3600 trials in {v['minutes_for_3600']:.1f} min (target <= 30): "
                         f"{'met' if v['minutes_for_3600'] <= 30 else 'NOT met'}; warm start-up median "
                         f"{fmt(v['startup_s_median'], ' s')} (target <= 0.1), first {fmt(v['startup_s_first'], ' s')}"))
    for net, d in out.get("peak_rss_mb", {}).items():
        for cfg, v in d.items():
            rows.append(("peak_rss_mb", f"{net} {cfg}", fmt(v, " MB"), ""))
    for net, d in (out.get("scale") or {}).items():
        for label, row in (d or {}).items():
            g = row.get("growth_vs_first")
            rows.append(("scale", f"{net} {label}", fmt(row["rtf"], "x"),
                         "ms/sim-s " + " ".join(f"{k} {fmt(x)}" for k, x in row["wall_ms_per_sim_s"].items())
                         + ("" if not g else "; growth " + " ".join(f"{k} {fmt(x)}x" for k, x in g.items()))))
    for net, d in (out.get("rtf_fusion") or {}).items():
        for rule, row in (d or {}).items():
            rel = row.get("vs_hellinger")
            rows.append((f"rtf_fusion_{rule}", f"{net} A4D100P3", fmt(row["rtf"], "x"),
                         f"{fmt(rel)} x hellinger (target >= 0.5): {'met' if rel and rel >= 0.5 else 'NOT met'}"))
    for net, d in (out.get("rtf_planner") or {}).items():
        for label, row in (d or {}).items():
            rel = row.get("vs_mi")
            rows.append((f"rtf_planner_{label}", f"{net} A4D100P3", fmt(row["rtf"], "x"),
                         f"{fmt(rel)} x mi" + ("" if label == "mi" else
                                              f" (target >= 200x: {'met' if row['rtf'] >= 200 else 'NOT met'})")))
    for net, d in (out.get("rtf_team") or {}).items():
        for label, row in (d or {}).items():
            rel = row.get("vs_independent")
            limit = 1 / 1.5 if label.startswith("bins") else 1 / 1.3  # at most +50 % / +30 % trial time
            name = f"rtf_{label}" if label.startswith("bins") else f"rtf_team_{label}"
            rows.append((name, f"{net} A4D100P3", fmt(row["rtf"], "x"),
                         f"{fmt(rel)} x independent" + ("" if label == "independent" else
                                                        f" (target >= {limit:.2f}: {'met' if rel and rel >= limit else 'NOT met'})")))
    for net, d in (out.get("rtf_motion") or {}).items():
        for label, row in (d or {}).items():
            rel = row.get("vs_random_turns")
            rows.append((f"rtf_motion_{label}", f"{net} A4D100P3", fmt(row["rtf"], "x"),
                         f"{fmt(rel)} x the random-turns target" + ("" if label == "random_turns" else
                                                                   f" (target >= 300x: {'met' if row['rtf'] >= 300 else 'NOT met'})")))
    for net, d in (out.get("next_hop") or {}).items():
        if d:
            rows.append(("next_hop", net, fmt(d["build_s"], " s"),
                         f"build (target <= 10 s downtown); read {d['load_s'] * 1e3:.0f} ms; {d['table_mb']:.2f} MB, "
                         f"{d['edges']} edges x {d['destinations']} destinations{' (a sample)' if d['sampled'] else ''}"))
    for net, d in (out.get("los_us") or {}).items():
        if d:
            rows.append(("los_us", net, "  ".join(f"{k} {fmt(v, ' us')}" for k, v in d.items()), ""))
    for net, d in (out.get("rtf_canyon") or {}).items():
        for label, row in (d or {}).items():
            rel = row.get("vs_plain")
            rows.append((f"rtf_canyon_{label}", f"{net} A4D100P3", fmt(row["rtf"], "x"),
                         f"{fmt(rel)} x plain" + (f" (target >= 100x: {'met' if row['rtf'] >= 100 else 'NOT met'})"
                                                   if label == "both" else "")))
    for net, d in (out.get("threads") or {}).items():
        for cfg, row in (d or {}).items():
            rows.append(("threads", f"{net} {cfg}", f"{fmt(row['rtf_1'], 'x')} -> {fmt(row['rtf_2'], 'x')}",
                         f"2 vs 1 thread {fmt(row['ratio'])}x (rounds {', '.join(fmt(x) for x in row['ratios'])}; "
                         f"target >= 1.5: {'met' if row['ratio'] >= 1.5 else 'NOT met'}); same trials: {row['same']}; "
                         f"rows split instead of the worker {fmt(row['rows_ratio'])}x; "
                         f"frame kernel alone {fmt(row['kernel_ratio'])}x"))
    for name, d in (out.get("users") or {}).items():
        for phase, row in (d or {}).items():
            limit = 0.95 if phase == "quiet" else 0.8
            rows.append((f"rtf_default_{name}", f"A4D100P3 {phase}", fmt(row["rtf_default"], "x"),
                         f"modes {','.join(sorted(set(row['modes'])))}" +
                         (f"; target >= 600x: {'met' if row['rtf_default'] >= 600 else 'NOT met'}"
                          if phase == "quiet" and name in ("grid9", "aguascalientes_downtown") else "")))
            rows.append((f"rtf_one_thread_{name}", f"A4D100P3 {phase}", fmt(row["rtf_one_thread"], "x"),
                         f"default / one thread {fmt(row['ratio'])}, the seeds' median ({', '.join(fmt(x) for x in row['ratios'])};"
                         f" never slower: >= {limit:g} {'met' if row['ratio'] >= limit else 'NOT met'})"))
    w = [max(len(r[i]) for r in rows) if rows else 0 for i in range(3)]
    print()
    for r in rows:
        print(f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:>{w[2]}}  {r[3]}")
    for k, info in extra["filter_info"].items():
        if info:
            print(f"filter frames on {k}: {info}")
    for k, r in extra["trials"].items():
        print(f"trials {k}: {r['trials']} trials, {r['captured']} captured, {r['sim_s']:.0f} s simulated "
              f"in {r['wall_s']:.1f} s loop wall")
    for k, pt in extra["per_tick"].items():
        print(f"wall us per tick of sim.dt {k}: " + " ".join(f"{g} {fmt(x)}" for g, x in pt.items()))
    for k, top in extra["top"].items():
        print(f"\nprofile {k}: top own time")
        for t in top[:10]:
            print(f"  {100 * t['own_share']:5.1f}% own {100 * t['cum_share']:5.1f}% cum {t['calls']:>9}  "
                  f"{t['func']}")
    for n in NOTES:
        print(f"note: {n}")


if __name__ == "__main__":
    sys.exit(main())
