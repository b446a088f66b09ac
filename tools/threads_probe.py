"""Where a trial's second thread pays (docs/benchmarks.md, "Where users run"; issue 28): trials in fresh
processes through the public API, each side's kernels placed by COSIM_THREADS / COSIM_WORKER, quiet and beside
a busy process (a bounded pure-Python loop this script starts and stops).

    python tools/threads_probe.py                                   # this checkout
    python tools/threads_probe.py --src /tmp/old --sides one,default # another checkout (a git worktree)

Sides: ``one`` (COSIM_THREADS=1), ``default`` (nothing set), ``worker`` (COSIM_WORKER=1: the belief worker
whatever the load), ``rows`` (COSIM_WORKER=0: no worker; the rows split where the machine is free). A4D100P3
with the paper's settings, 120 s; each map's sides alternate seed by seed after one warm-up trial per side.
Prints one line per phase, map and side: rtf over the seeds (simulated time / loop wall time), each seed's rtf,
and where the default's kernels ran (``?`` for a checkout without the belief backend).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHILD = r"""
import json, sys
import cosim
a = json.loads(sys.argv[1])
sc = cosim.load_scenario(a["path"], a["over"])
with cosim.Simulation(sc, seed=a["seed"], agent_seed=1000 + a["seed"]) as sim:
    s = sim.run()
    try:
        mode = sim.parts.backend.mode
    except AttributeError:
        mode = "?"
print(json.dumps({"rtf": s["timing"]["real_time_factor"], "sim": s["sim_time_s"],
                  "wall": s["timing"]["loop_wall_time_s"], "mode": mode}))
"""
BUSY = "import time\nt = time.monotonic()\nwhile time.monotonic() - t < 1800:\n    pass\n"
SIDES = {"one": {"COSIM_THREADS": "1"}, "default": {}, "worker": {"COSIM_WORKER": "1"}, "rows": {"COSIM_WORKER": "0"}}
MAPS = {"aguascalientes_downtown": "aguascalientes_paper.toml", "grid9": "paper_sim_grid9.toml"}


def trial(src: Path, name: str, seed: int, side: str, max_time_s: float) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("COSIM_THREADS", "COSIM_WORKER")}
    env.update(SIDES[side])
    env["PYTHONPATH"] = str(src)
    arg = json.dumps({"path": str(src / "scenarios" / MAPS[name]), "seed": seed,
                      "over": [f'network.name="{name}"', f"sim.max_time_s={max_time_s}", "agents.count=4",
                               "comms.radius_frac=1.0", "planner.horizon_edges=3"]})
    out = subprocess.run([sys.executable, "-c", CHILD, arg], capture_output=True, text=True, env=env, cwd=str(src),
                         timeout=900)
    if out.returncode:
        raise SystemExit(f"trial failed ({name}, {side}, seed {seed}): {out.stderr[-1500:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", default=str(ROOT), help="the checkout to run (default: this one)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    ap.add_argument("--sides", default="one,default,worker,rows", help=f"comma-separated: {', '.join(SIDES)}")
    ap.add_argument("--maps", default=",".join(MAPS), help=f"comma-separated: {', '.join(MAPS)}")
    a = ap.parse_args(argv)
    src, sides, maps = Path(a.src).resolve(), a.sides.split(","), a.maps.split(",")
    bad = [s for s in sides if s not in SIDES] + [m for m in maps if m not in MAPS]
    if bad:
        ap.error(f"unknown side or map: {', '.join(bad)}")
    for phase in ("quiet", "busy"):
        busy = subprocess.Popen([sys.executable, "-c", BUSY]) if phase == "busy" else None
        try:
            for name in maps:
                for s in sides:  # warm-up: each side's kernels compiled or loaded
                    trial(src, name, 99, s, 5.0)
                rows: dict[str, list[dict]] = {s: [] for s in sides}
                for k, seed in enumerate(a.seeds):
                    for s in sides if k % 2 == 0 else sides[::-1]:
                        rows[s].append(trial(src, name, seed, s, 120.0))
                for s in sides:
                    rs = rows[s]
                    rtf = sum(r["sim"] for r in rs) / sum(r["wall"] for r in rs)
                    seeds = ", ".join(f"{r['rtf']:.0f}" for r in rs)
                    ran = "/".join(sorted({r["mode"] for r in rs}))
                    print(f"{phase} {name} {s}: {rtf:.0f}x (seeds {seeds}; ran {ran})", flush=True)
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
