"""Where a tick goes on one thread (docs/benchmarks.md, "Where a tick goes on one thread"): the engine's own stage timers
(cosim.engine.StageTimes, which keep the kernels on the loop's thread) over the paper's A4D100P3 on the downtown
city and grid9, µs of wall time per tick of sim.dt.

    python tools/stage_profile.py [--repeats 3] [--seeds 11 12 13 14 15]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ["COSIM_THREADS"] = "1"  # before numba starts: the stages of one thread

import cosim  # noqa: E402
from cosim.engine import Runner, StageTimes  # noqa: E402
from cosim.report.tables import markdown  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MAPS = {"aguascalientes_downtown": "aguascalientes_paper.toml", "grid9": "paper_sim_grid9.toml"}
STAGES = ("filters", "fusion", "sumo", "flight", "planning", "other", "total")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15])
    ap.add_argument("--max-time", type=float, default=120.0, help="sim.max_time_s of each trial")
    a = ap.parse_args(argv)
    rows = []
    with Runner() as runner:
        for name, toml in MAPS.items():
            over = [f'network.name="{name}"', f"sim.max_time_s={a.max_time}", "agents.count=4",
                    "comms.radius_frac=1.0", "planner.horizon_edges=3"]
            path = ROOT / "scenarios" / toml
            cosim.run_trial(cosim.load_scenario(path, over[:1] + ["sim.max_time_s=10"] + over[2:]), 99, 1099,
                            runner=runner)  # warm-up
            sc = cosim.load_scenario(path, over)
            for rep in range(a.repeats):
                timer, ticks, loop, sim = StageTimes(), 0, 0.0, 0.0
                for s in a.seeds:
                    summ = cosim.run_trial(sc, s, 1000 + s, observers=[timer], runner=runner)
                    ticks += summ["steps"]
                    loop += summ["timing"]["loop_wall_time_s"]
                    sim += summ["sim_time_s"]
                us = {k: 1e6 * v / ticks for k, v in timer.seconds.items()}
                us["other"] = 1e6 * loop / ticks - sum(us.values())
                us["total"] = 1e6 * loop / ticks
                rows.append([name, rep + 1] + [f"{us.get(k, 0.0):.1f}" for k in STAGES] + [f"{sim / loop:.0f}"])
                print(f"{name} repeat {rep + 1}: {sim / loop:.0f}x", file=sys.stderr, flush=True)
    print(markdown(["map", "repeat", *(f"{k} (µs/tick)" for k in STAGES), "rtf"], rows, right=range(2, 10)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
