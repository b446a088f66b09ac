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
                          destinations, and destinations with street speeds), beside the paper's random-turns
                          target; rows rtf_motion_<model>
rtf_track                 {net: {label: {rtf, vs_search}}}  A4D100P3 in a search, and in track mode (sim.mission =
                          "track", run to the limit) with mi and with the follow planner (street speeds, trips
                          target); rows rtf_track_mi, rtf_track_follow (target >= 500x)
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
Missing networks: a net with a recipe in ``networks/`` is imported into the cache; a net that still cannot
be had is skipped with a note (null in the JSON). The benchmarks themselves are library functions,
:mod:`cosim.study.bench`; this script is their command line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

from cosim.study.bench import KEYS, TRIAL_NET, Bench, compare_commits, compare_lines, report, run_suite

ROOT = Path(__file__).resolve().parent.parent


def load_beside(name: str):
    """A module from this script's folder (tools/), without editing sys.path."""
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # (before it runs: its dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


def write_json(path: str, out: dict, **kw) -> None:
    from cosim.common.atomic import write_text

    write_text(path, json.dumps(out, **kw) + "\n", key="--json")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--compare", metavar="REV", help="only: rtf of commit REV vs this checkout, interleaved")
    ap.add_argument("--rounds", type=int, default=6, help="with --compare: old/new pairs (default 6)")
    ap.add_argument("--quick", action="store_true", help="fewer repeats, shorter trials (a smoke run)")
    ap.add_argument("--only", help="comma-separated keys: " + ",".join(KEYS))
    ap.add_argument("--json", help="write the figures here (atomically)")
    args = ap.parse_args(argv)
    b = Bench(ROOT, quick=args.quick, reference=load_beside("reference_filter").ReferenceFilter)
    if args.compare:
        if b.net(TRIAL_NET) is None:
            ap.error(f"--compare needs the {TRIAL_NET} network")
        out = compare_commits(b, args.compare, args.rounds, b.seeds, b.trial_s)
        print("\n".join(compare_lines(out)))
        print(json.dumps(out, indent=1))
        if args.json:
            write_json(args.json, out, indent=1)
        return 0
    only = set(KEYS) if not args.only else {k.strip() for k in args.only.split(",") if k.strip()}
    unknown = only - set(KEYS)
    if unknown:
        ap.error(f"unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(KEYS)}")
    t_all = time.perf_counter()
    out, extra = run_suite(b, only)
    report(out, extra, b.notes)
    print(f"total bench time {time.perf_counter() - t_all:.0f} s", file=sys.stderr, flush=True)
    if args.json:
        write_json(args.json, out, indent=2, allow_nan=False)
        print(f"wrote {args.json}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
