"""Sweeps and memory: trials per minute of a 2-worker sweep with its start-up times (``trials_per_min``), and
one trial's peak resident memory in a fresh process (``peak_rss_mb``)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

from .context import Bench


def bench_sweep(sc, trials: int, workers: int = 2) -> dict:
    """``trials`` trials of ``sc`` through :func:`cosim.study.executors.run_local` on ``workers`` processes."""
    from cosim.study.executors import run_local

    tasks = [{"config": sc.name, "trial": k, "master_seed": 0, "world_seed": k, "agent_seed": 1000 + k,
              "scenario": sc, "trial_timeout_s": None} for k in range(trials)]
    recs: list = []
    t0 = time.perf_counter()
    run_local(iter(tasks), recs.append, workers=workers)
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
    return {"trials_per_min": tpm, "trials": len(recs), "failed": fails, "workers": workers,
            "runner": "cosim.study.executors.run_local",
            "wall_s": wall, "mean_sim_time_s": statistics.fmean(sim) if sim else None,
            "startup_s_median": statistics.median(later or starts) if starts else None,
            "startup_s_max_warm": max(later) if later else None,
            "startup_s_first": max(v[0] for v in by_worker.values()) if by_worker else None,
            "minutes_for_3600": 3600 / tpm}


#: one trial, run by the wrapper below in a process of its own
RSS_CHILD = """
import json, sys
from cosim.config.scenario import load_scenario
from cosim.engine import Runner
a = json.loads(sys.argv[1])
sc = load_scenario(a["path"], a["over"])
with Runner() as r:
    s = r.run(sc, seed=a["seed"], agent_seed=1000 + a["seed"])
print(s["status"], s["sim_time_s"])
"""
#: the child's peak RSS, as its parent sees it
RSS_WRAP = """
import resource, subprocess, sys
subprocess.run([sys.executable, "-c", sys.argv[1], sys.argv[2]], check=True, stdout=subprocess.DEVNULL)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def bench_rss(b: Bench, net_name: str, cfg: str, max_time_s: float) -> float:
    """MB of peak resident memory of one trial of ``cfg`` in a fresh subprocess (RUSAGE_CHILDREN)."""
    path, over = b.scenario_args(cfg, net_name, max_time_s)
    arg = json.dumps({"path": path, "over": over, "seed": 0})
    out = subprocess.run([sys.executable, "-c", RSS_WRAP, RSS_CHILD, arg], check=True, capture_output=True, text=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0  # ru_maxrss is KiB on Linux
