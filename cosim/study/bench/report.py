"""The printed report of a run: the machine, then one row per figure with its target (docs/benchmarks.md and the
README quote these rows), then the detail (filter frames, trials, µs per tick, the profile's top functions)."""

from __future__ import annotations

import platform
import subprocess

import numpy as np

from .context import GROUPS, fmt


def machine() -> dict:
    """Python, numpy, the CPU (lscpu), numba and the versions cosim records."""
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


def report(out: dict, extra: dict, notes: list[str] = ()) -> None:
    """Print the machine, one row per figure (key, where, value, target) and the extra detail of a run."""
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
    for net, d in (out.get("rtf_track") or {}).items():
        for label, row in (d or {}).items():
            rel = row.get("vs_search")
            rows.append((f"rtf_{label}", f"{net} A4D100P3", fmt(row["rtf"], "x"),
                         f"{fmt(rel)} x search" + ("" if label == "search" else
                                                   f" (target >= 500x: {'met' if row['rtf'] >= 500 else 'NOT met'})")))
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
    for n in notes:
        print(f"note: {n}")
