"""An older commit against this checkout (``--compare REV``): the rtf of the same trials, old and new in fresh
subprocesses, alternating which goes first."""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from .context import TRIAL_CONFIGS, TRIAL_NET, Bench, config_overrides, log

#: the trials of one side; it runs in the side's own checkout (this checkout's engine, or the first API,
#: cosim.sim.TrialRunner, of an older commit)
COMPARE_CHILD = r"""
import json, sys, time
try:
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


def compare_overrides(cfg: str, max_time_s: float) -> list[str]:
    """The overrides of ``cfg`` on the trial net; ``sim.max_time_s`` last (the child's warm-up replaces it)."""
    over = config_overrides(cfg, TRIAL_NET, max_time_s)
    return [o for o in over if not o.startswith("sim.max_time_s")] + [f"sim.max_time_s={max_time_s}"]


def compare_commits(b: Bench, rev: str, rounds: int, seeds: list[int], max_time_s: float) -> dict:
    """rtf of ``rev`` and of this checkout on the same trials, alternating old/new for ``rounds`` rounds in
    fresh subprocesses (the machine's speed drifts by +-25 %, so only ratios within a round are compared)."""
    root = b.root
    wt = Path(tempfile.mkdtemp(prefix="cosim-bench-old-"))
    subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(wt / "old"), rev], check=True,
                   capture_output=True)
    try:
        over = {cfg: compare_overrides(cfg, max_time_s) for cfg in TRIAL_CONFIGS}
        arg = json.dumps({"path": str(b.paper_toml), "over": over, "cfgs": list(TRIAL_CONFIGS), "seeds": seeds})
        runs: dict = {"old": [], "new": []}
        for k in range(rounds):
            for side in (("old", "new") if k % 2 == 0 else ("new", "old")):
                src = wt / "old" if side == "old" else root
                env = dict(os.environ, PYTHONPATH=str(src))
                log(f"compare round {k + 1}/{rounds}: {side} ...")
                out = subprocess.run([sys.executable, "-c", COMPARE_CHILD, arg], check=True, capture_output=True,
                                     text=True, cwd=str(src), env=env)
                runs[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
        ratios = {cfg: sorted(n[cfg] / o[cfg] for o, n in zip(runs["old"], runs["new"])) for cfg in TRIAL_CONFIGS}
        return {"rev": subprocess.run(["git", "-C", str(root), "rev-parse", "--short", rev], capture_output=True,
                                      text=True).stdout.strip(), "rounds": rounds, "seeds": seeds,
                "max_time_s": max_time_s, "rtf_old": runs["old"], "rtf_new": runs["new"],
                "new_over_old": ratios, "new_over_old_median": {c: statistics.median(v) for c, v in ratios.items()}}
    finally:
        subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(wt / "old")], capture_output=True)
        shutil.rmtree(wt, ignore_errors=True)


def compare_lines(out: dict) -> list[str]:
    """The report's lines of a comparison: new/old per configuration, median and rounds."""
    return [f"rtf new/old {cfg}: median {statistics.median(v):.3f} (rounds: {', '.join(f'{x:.3f}' for x in v)})"
            for cfg, v in out["new_over_old"].items()]
