"""A run of the benchmarks: the keys asked for, measured in the order of :data:`KEYS`, into the JSON's dict."""

from __future__ import annotations

import sys
import tempfile
import time

from .context import (CANYON_CONFIGS, CANYON_NET, FUSION_NET, FUSION_RULES, KEYS, MICRO_NETS, MOTION_CONFIGS,
                      PLANNER_CONFIGS, TEAM_CONFIGS, TRACK_CONFIGS, TRIAL_CONFIGS, TRIAL_NET, Bench, log)
from .kernels import bench_filter, bench_fusion, bench_los, bench_plan
from .scale import bench_scale, bench_threads
from .sweeps import bench_rss, bench_sweep
from .trials import profile_trial, rtf_rows, run_trials_median, stage_times
from .users import bench_users

#: the keys measured on whole trials of the trial net (aguascalientes_centro)
TRIAL_KEYS = {"rtf", "time_share", "rtf_rrd", "rrd_mb_per_uav_min", "trials_per_min", "peak_rss_mb"}


def run_suite(b: Bench, only: set[str]) -> tuple[dict, dict]:
    """Measure the keys in ``only``; returns the figures (the JSON: exactly these keys, in :data:`KEYS`'
    order) and the detail the report prints below them (filter frames, trials, µs per tick, profiles)."""
    res: dict = {}
    extra: dict = {"filter_info": {}, "top": {}, "trials": {}, "per_tick": {}}
    kernels(b, only, res, extra)
    whole_trials(b, only, res, extra)
    if "scale" in only:
        res["scale"] = bench_scale(b, extra)
    config_rows(b, only, res)
    if "next_hop" in only:
        res["next_hop"] = next_hop(b)
    canyon(b, only, res)
    if "threads" in only:
        net = b.net(TRIAL_NET)
        res["threads"] = {TRIAL_NET: None if net is None else bench_threads(b, b.trial_s, b.seeds,
                                                                            rounds=b.pick(1, 6))}
    if "users" in only:
        res["users"] = bench_users(b, b.trial_s, b.seeds, busy=not b.quick)
    return {k: res[k] for k in KEYS if k in res}, extra


def kernels(b: Bench, only: set[str], res: dict, extra: dict) -> None:
    if only & {"filter_step_us", "reference_filter_step_us"}:
        res["filter_step_us"], res["reference_filter_step_us"] = {}, {}
        if b.reference is None:
            b.note("no reference filter given: reference_filter_step_us skipped")
        for name in MICRO_NETS:
            log(f"filter step on {name} ...")
            a, r, info = bench_filter(b, name, repeats=b.pick(3, 7), frames=b.pick(10, 40), warmup=b.pick(5, 20))
            res["filter_step_us"][name], res["reference_filter_step_us"][name] = a, r
            extra["filter_info"][name] = info
    if "fusion_us" in only:
        res["fusion_us"] = {}
        for name in MICRO_NETS:
            log(f"fusion on {name} ...")
            res["fusion_us"][name] = bench_fusion(b, name, calls=b.pick(30, 200))
    if "plan_us" in only:
        res["plan_us"] = {}
        for name in MICRO_NETS + (FUSION_NET,):
            log(f"planning on {name} ...")
            res["plan_us"][name] = bench_plan(b, name, calls=b.pick(30, 200))


def whole_trials(b: Bench, only: set[str], res: dict, extra: dict) -> None:
    """The rows of the paper's configurations on the trial net: rtf, stage shares, recordings, sweeps, memory."""
    if not only & TRIAL_KEYS:
        return
    if b.net(TRIAL_NET) is None:
        b.note(f"{TRIAL_NET} is not available: whole-trial figures skipped")
        return
    T, seeds, q = b.trial_s, b.seeds, b.quick
    # warm-up: network load, SUMO start, any JIT compilation
    b.runner.run(b.scenario(TRIAL_NET, "A2D100P3", 5.0), seed=99)
    if "rtf" in only:
        res["rtf"] = {TRIAL_NET: {}}
        for cfg in TRIAL_CONFIGS:
            log(f"rtf {cfg} on {TRIAL_NET} ({len(seeds)} seeds, max {T:g} s) ...")
            r = run_trials_median(b, b.scenario(TRIAL_NET, cfg, T), seeds, repeats=b.pick(1, 5))
            res["rtf"][TRIAL_NET][cfg] = r["rtf"]
            extra["trials"][f"rtf {cfg}"] = r
    if "time_share" in only:
        res["time_share"] = {TRIAL_NET: {}}
        for cfg in TRIAL_CONFIGS:
            log(f"profile {cfg} on {TRIAL_NET} ...")
            share, per_tick, _ = stage_times(b, b.scenario(TRIAL_NET, cfg, T), seeds)
            res["time_share"][TRIAL_NET][cfg] = share
            extra["per_tick"][f"{TRIAL_NET} {cfg}"] = per_tick
            _, _, top = profile_trial(b, b.scenario(TRIAL_NET, cfg, T), seeds)
            extra["top"][f"{TRIAL_NET} {cfg}"] = top
    if only & {"rtf_rrd", "rrd_mb_per_uav_min"}:
        res["rtf_rrd"], res["rrd_mb_per_uav_min"] = {TRIAL_NET: {}}, {TRIAL_NET: {}}
        with tempfile.TemporaryDirectory(prefix="cosim-bench-") as d:
            for cfg in TRIAL_CONFIGS:
                log(f"rtf with --rrd {cfg} on {TRIAL_NET} ...")
                r = run_trials_median(b, b.scenario(TRIAL_NET, cfg, T), seeds[:1] if q else seeds[:3],
                                      repeats=b.pick(1, 5), rrd_dir=d)
                res["rtf_rrd"][TRIAL_NET][cfg] = r["rtf"]
                res["rrd_mb_per_uav_min"][TRIAL_NET][cfg] = r["rrd_mb_per_uav_min"]
                extra["trials"][f"rrd {cfg}"] = r
    if "trials_per_min" in only:
        log(f"2-worker sweep of A4D100P3 on {TRIAL_NET} ...")
        res["trials_per_min"] = {TRIAL_NET: {"A4D100P3": bench_sweep(b.scenario(TRIAL_NET, "A4D100P3", T),
                                                                     trials=b.pick(6, 20))}}
    if "peak_rss_mb" in only:
        res["peak_rss_mb"] = {TRIAL_NET: {}}
        for cfg in ("A4D100P3", "A6D100P5"):
            log(f"peak RSS {cfg} on {TRIAL_NET} ...")
            res["peak_rss_mb"][TRIAL_NET][cfg] = bench_rss(b, TRIAL_NET, cfg, T)


def config_rows(b: Bench, only: set[str], res: dict) -> None:
    """A4D100P3 on the downtown city with each fusion rule, planner, team mode and target/filter motion."""
    T, seeds, reps = b.trial_s, b.seeds, b.pick(1, 3)

    def rows(key, cfgs, ref, warm_extra):
        net = b.net(FUSION_NET)
        res[key] = {FUSION_NET: None if net is None else rtf_rows(
            b, {label: b.scenario(FUSION_NET, "A4D100P3", T, over) for label, over in cfgs.items()}, ref,
            b.scenario(FUSION_NET, "A2D100P3", 5.0, warm_extra), seeds, reps, f"{key} on {FUSION_NET}")}

    if "rtf_fusion" in only:
        rows("rtf_fusion", {rule: [f"comms.fusion={rule}"] for rule in FUSION_RULES}, "hellinger", [])
    if "rtf_planner" in only:
        rows("rtf_planner", PLANNER_CONFIGS, "mi", ["planner.kind=eig"])
    if "rtf_team" in only:
        rows("rtf_team", TEAM_CONFIGS, "independent", ["planner.team=partition", "comms.bins_m=25"])
    if "rtf_motion" in only:
        rows("rtf_motion", MOTION_CONFIGS, "random_turns", MOTION_CONFIGS["trips_destinations"])
    if "rtf_track" in only:
        rows("rtf_track", TRACK_CONFIGS, "search", TRACK_CONFIGS["track_follow"])


def next_hop(b: Bench) -> dict:
    """The destinations model's next-hop table on the downtown city and grid30: built afresh, read, its size."""
    from cosim.world.routes import destinations

    out: dict = {}
    for name in (FUSION_NET, "grid30"):
        net = b.net(name)
        if net is None:
            out[name] = None
            continue
        t0 = time.perf_counter()
        tbl = destinations(net, cache=False)  # afresh: what a first trial on a new network waits for
        build = time.perf_counter() - t0
        destinations(net)  # (into the cache, if it is not there)
        t0 = time.perf_counter()
        destinations(net)
        load = time.perf_counter() - t0
        out[name] = {"build_s": build, "load_s": load, "table_mb": tbl.next_edge.nbytes / 1e6,
                     "destinations": int(len(tbl.dest)), "sampled": bool(tbl.sampled),
                     "edges": int(net.n_edges), "dest_mb_per_uav": 4 * 4000 / 1e6}
        print(f"next_hop {name}: built in {build:.2f} s, read in {load:.3f} s, {tbl.next_edge.nbytes / 1e6:.2f} MB "
              f"({net.n_edges} edges x {len(tbl.dest)} destinations)", file=sys.stderr, flush=True)
    return out


def canyon(b: Bench, only: set[str], res: dict) -> None:
    """Line of sight on Monaco's buildings, and the urban canyon's rows (scenarios/monaco_canyon.toml)."""
    if not only & {"los_us", "rtf_canyon"}:
        return
    net = b.net(CANYON_NET)
    if net is None:
        res.update({k: {CANYON_NET: None} for k in ("los_us", "rtf_canyon") if k in only})
        return
    if "los_us" in only:
        log(f"line of sight on {CANYON_NET} ...")
        res["los_us"] = {CANYON_NET: bench_los(net, calls=b.pick(300, 3000))}
    if "rtf_canyon" in only:
        from cosim.config.scenario import load_scenario

        T = b.trial_s
        res["rtf_canyon"] = {CANYON_NET: rtf_rows(
            b, {label: load_scenario(b.canyon_toml, [f"sim.max_time_s={T}", *over])
                for label, over in CANYON_CONFIGS.items()}, "plain",
            load_scenario(b.canyon_toml, ["sim.max_time_s=5", *CANYON_CONFIGS["both"]]), b.seeds, b.pick(1, 3),
            f"rtf_canyon on {CANYON_NET}")}
