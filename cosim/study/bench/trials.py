"""Whole trials in the bench's own process: real-time factors over seeds, repeats and warm-ups, rows of
configurations compared on the same seeds, and where a trial's time goes (keys ``rtf``, ``time_share``,
``rtf_rrd``, ``rrd_mb_per_uav_min`` and the ``rtf_<group>`` rows)."""

from __future__ import annotations

import copy
import cProfile
import gc
import os
import pstats
import statistics
from pathlib import Path

from .context import GROUPS, Bench, log


def run_trials(b: Bench, sc, seeds, rrd_dir: str | None = None) -> dict:
    """Run ``sc`` for each seed (one Runner); rtf = total simulated / total loop wall time. Starts with a full
    garbage collection: a one-seed row once took 85-115x instead of 150-180x when the collector's full pass
    over this process's heap (2.3e5 objects after the rtf section, ~90 ms) fell inside it."""
    from cosim.study.trial import run_trial

    gc.collect()

    sim = wall = 0.0
    caps = 0
    rrd_bytes = 0
    uav_min = 0.0
    rtfs = []
    for s in seeds:
        rrd = None if rrd_dir is None else os.path.join(rrd_dir, f"{sc.name}-{s}.rrd")
        summ = run_trial(sc, s, 1000 + s, rrd=rrd, runner=b.runner)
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


def warm_up(b: Bench, sc) -> None:
    """One short untimed trial of ``sc`` (5 s simulated): its kernels compiled or loaded, SUMO started."""
    from cosim.study.trial import run_trial

    short = copy.deepcopy(sc)
    short.sim.max_time_s = min(5.0, sc.sim.max_time_s)
    run_trial(short, 99, runner=b.runner)


def check_warm(label: str, rtfs: list[float]) -> None:
    """Fail loudly when the first timed trial of a row ran more than 3x slower than the rest's median: it timed
    a compilation (or a cold cache), not the trial."""
    if len(rtfs) >= 3:
        rest = statistics.median(rtfs[1:])
        if rtfs[0] * 3.0 < rest:
            raise RuntimeError(f"{label}: the first timed trial ran at {rtfs[0]:.0f}x, the rest at {rest:.0f}x "
                               "(median): it timed a compile or a cold start, not the trial (warm up first)")


def run_trials_median(b: Bench, sc, seeds, repeats: int, rrd_dir: str | None = None) -> dict:
    """:func:`run_trials` ``repeats`` times (the same trials, bit for bit) after a warm-up of ``sc``
    (:func:`warm_up`; the first repeat's trials are checked by :func:`check_warm`); rtf is the median repeat's."""
    warm_up(b, sc)
    runs = [run_trials(b, sc, seeds, rrd_dir) for _ in range(repeats)]
    check_warm(f"{sc.name} {sc.agents.count} UAVs", [r for run in runs for r in run["rtfs"]])
    runs.sort(key=lambda r: r["rtf"])
    out = dict(runs[len(runs) // 2])
    out["repeats"] = repeats
    out["rtf_all"] = [r["rtf"] for r in runs]
    return out


def rtf_rows(b: Bench, scenarios: dict, ref: str, warmup, seeds, repeats: int, what: str) -> dict:
    """A4D100P3-style rows: rtf of each labelled scenario on the same seeds (median of ``repeats``), and each
    one's ratio to the ``ref`` row as ``vs_<ref>``; ``warmup`` runs first (compilation, SUMO start)."""
    b.runner.run(warmup, seed=99)
    rows = {}
    for label, sc in scenarios.items():
        log(f"{what}: {label} ({len(seeds)} seeds, max {sc.sim.max_time_s:g} s) ...")
        r = run_trials_median(b, sc, seeds, repeats=repeats)
        rows[label] = {"rtf": r["rtf"], "captured": r["captured"], "trials": r["trials"]}
    base = rows[ref]["rtf"]
    for label in rows:
        rows[label][f"vs_{ref}"] = rows[label]["rtf"] / base if base else None
    return rows


# ------------------------------------------------------------ where a trial's time goes
#: stage entry points of the engine's loop (cosim/engine/trial.py unless a file is named) -> group
ENGINE = "cosim/engine/trial.py"
STAGES = {("cosim/world/traffic.py", "advance"): "sumo", (ENGINE, "camera_frame"): "filters",
          (ENGINE, "comms"): "fusion", (ENGINE, "plan"): "planning"}


def attribute(stats: pstats.Stats, ticks: int) -> tuple[dict, dict, list]:
    """Shares of the loop's time per stage, from the cumulative times of the stage entry points.

    sumo = ``Traffic.advance`` (cosim.world.traffic + libsumo); filters = ``Trial.camera_frame``
    (cosim.belief.particles, cosim.agents.camera); fusion = ``Trial.comms`` (cosim.agents.radio, the
    fusion rule, ParticleBank.fuse_inboxes or apply_pmfs); planning = ``Trial.plan`` (cosim.planning and the kappa
    mask, RoadNetwork.edges_near); other = the rest of ``Trial.advance`` (UAV kinematics in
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


def stage_times(b: Bench, sc, seeds) -> tuple[dict, dict, dict]:
    """Shares of loop time per stage, from the engine's own stage timings (a StageTimes observer).

    Same stages as :func:`attribute`, but without cProfile's per-call overhead (which inflates the
    Python-call-heavy stages, SUMO's pose queries and UAV kinematics, several-fold); UAV flight is in
    "other", as in :func:`attribute`. Returns shares, wall us per tick of sim.dt, and the totals.
    """
    from cosim.engine import StageTimes
    from cosim.study.trial import run_trial

    timer = StageTimes()
    ticks = 0
    sim = loop = 0.0
    for s in seeds:
        summ = run_trial(sc, s, 1000 + s, observers=[timer], runner=b.runner)
        ticks += summ["steps"]
        sim += summ["sim_time_s"]
        loop += summ["timing"]["loop_wall_time_s"]
    acc = {g: timer.seconds.get(g, 0.0) for g in GROUPS}
    acc["other"] = max(0.0, loop - sum(acc[g] for g in GROUPS if g != "other"))
    loop = loop or 1.0
    return ({g: acc[g] / loop for g in GROUPS}, {g: 1e6 * acc[g] / max(1, ticks) for g in GROUPS},
            {"ticks": ticks, "sim_s": sim, "loop_s": loop, "flight_s": timer.seconds["flight"]})


def profile_trial(b: Bench, sc, seeds) -> tuple[dict, dict, list]:
    """cProfile over the trials of ``seeds`` (the same seeds as the rtf runs), attributed by stage."""
    prof = cProfile.Profile()
    ticks = 0
    for s in seeds:
        prof.enable()
        summ = b.runner.run(sc, s, 1000 + s)
        prof.disable()
        ticks += summ["steps"]
    return attribute(pstats.Stats(prof), ticks)
