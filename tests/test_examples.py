"""The scripts in examples/ run as a user would run them (together well under 20 s)."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EX = REPO / "examples"


def run(*args, cwd=None):
    proc = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_step_and_look_prints_beliefs_as_the_trial_runs(tmp_path):
    out = run(EX / "step_and_look.py", "--seed", "4", "--every", "5", cwd=tmp_path)
    lines = [ln for ln in out.splitlines() if ln.startswith("t = ")]
    assert len(lines) >= 5 and "mass on target's edge" in lines[0]
    assert out.splitlines()[-1].startswith("Captured")


def test_custom_planner_runs_in_cosim_run_and_cosim_sweep(tmp_path):
    """examples/greedy_lab.toml with cosim run; examples/greedy_sweep.toml (GreedyMass, and PeakSeeker with
    Settings of its own, against the MI planner) with cosim sweep on two spawned workers."""
    out = run("-m", "cosim.cli", "run", EX / "greedy_lab.toml", "--seed", "3", "--quiet", cwd=tmp_path)
    assert "greedy_lab" in out and ("Captured" in out or "Not captured" in out)
    db = tmp_path / "g.db"
    subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(EX / "greedy_sweep.toml"), "--db", str(db),
                    "--workers", "2", "--quiet"], check=True, timeout=300, cwd=tmp_path)
    con = sqlite3.connect(db)
    rows = con.execute("SELECT config, status FROM trials ORDER BY config, trial").fetchall()
    assert len(rows) == 12 and {c for c, _ in rows} == {"A2Greedy", "A2P3", "A2Peak"}
    assert all(s in ("captured", "censored") for _, s in rows), rows
    # PeakSeeker's own setting (its Settings dataclass) reached the workers' trials
    import json

    conf = json.loads(con.execute("SELECT summary_json FROM trials WHERE config = 'A2Peak'").fetchone()[0])["config"]
    assert conf["planner"]["kind"] == "my_planners:PeakSeeker" and conf["planner"]["horizon_m"] == 200.0
    assert conf["planner"]["avoid_weight"] == 10.0


def test_trace_observer_writes_a_csv(tmp_path):
    out = run(EX / "trace_observer.py", "--seed", "7", "--out", tmp_path / "trace.csv", cwd=tmp_path)
    assert "wrote" in out
    lines = (tmp_path / "trace.csv").read_text().splitlines()
    assert lines[0].startswith("t_s,target_x") and len(lines) > 20


def test_env_random_policy_prints_returns(tmp_path):
    import pytest

    pytest.importorskip("pettingzoo")
    out = run(EX / "env_random_policy.py", "--episodes", "2", cwd=tmp_path)
    lines = [ln for ln in out.splitlines() if ln.startswith("episode")]
    assert len(lines) == 2 and "return" in lines[0]
