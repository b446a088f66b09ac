"""Where users run (``users``): each trial in a fresh process through the public API, with the default
thread choice against one thread, on a quiet machine and beside a busy process."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from .context import USER_MAPS, Bench, log
from .trials import check_warm

#: one user's trial: cosim.Simulation as ``cosim run`` drives it, and where its kernels ran
USER_CHILD = r"""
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

#: a bounded busy loop on one core
BUSY = "import time\nt = time.monotonic()\nwhile time.monotonic() - t < {limit}:\n    pass\n"


def user_trial(path: Path, over: list[str], seed: int, threads: str | None) -> dict:
    """One trial in a fresh process, through the public API, with ``COSIM_THREADS`` unset (None) or set."""
    env = dict(os.environ)
    env.pop("COSIM_THREADS", None)
    env.pop("COSIM_WORKER", None)
    if threads is not None:
        env["COSIM_THREADS"] = threads
    arg = json.dumps({"path": str(path), "over": over, "seed": seed})
    out = subprocess.run([sys.executable, "-c", USER_CHILD, arg], capture_output=True, text=True, env=env,
                         timeout=900)
    if out.returncode != 0:
        raise RuntimeError(f"user trial failed: {out.stderr[-2000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    if r["status"] == "failed":
        raise RuntimeError(f"user trial failed ({path.name}, {over}, seed {seed})")
    return r


def bench_users(b: Bench, T: float, seeds: list[int], busy: bool = True) -> dict:
    """The users' rows (``users``): per map, quiet and beside a busy process."""
    out: dict = {}
    for name, (toml, net_name) in USER_MAPS.items():
        if b.net(net_name) is None:
            out[name] = None
            continue
        path = b.root / "scenarios" / toml
        over = [f'network.name="{net_name}"', f"sim.max_time_s={T}", "agents.count=4", "comms.radius_frac=1.0",
                "planner.horizon_edges=3"]
        out[name] = {}
        for phase in ("quiet", "busy") if busy else ("quiet",):
            proc = None
            if phase == "busy":  # one core taken by a bounded loop, stopped in any case
                proc = subprocess.Popen([sys.executable, "-c", BUSY.format(limit=1800)])
            try:
                for th in (None, "1"):  # warm-up: the kernels of both thread counts compiled or loaded
                    user_trial(path, over[:1] + ["sim.max_time_s=5"] + over[2:], 99, th)
                rows: dict = {"default": [], "one": []}
                for k, seed in enumerate(seeds):
                    log(f"users {name} ({phase}) seed {seed} ...")
                    order = ("default", "one") if k % 2 == 0 else ("one", "default")
                    if phase == "busy":  # A B B A: the busy machine's drift within a seed cancels
                        order = order + order[::-1]
                    for side in order:
                        rows[side].append(user_trial(path, over, seed, None if side == "default" else "1"))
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
