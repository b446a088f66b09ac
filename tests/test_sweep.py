"""cosim.sweep: sweep files, CRN seeds, local and Dask execution, the resumable store, --show.

The execution tests run real trials (sweeps/smoke.toml and small variants on the built-in grids);
no module of ours is mocked.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.cli.main import build_parser
from cosim.cli.main import main as cli_main
from cosim.common.errors import UserError
from cosim.config.scenario import Scenario, load_scenario, parse_override
from cosim.study.executors import run_local
from cosim.study.store import ResultsStore
from cosim.study.sweep import agent_seed, config_key, load_sweep, run_argv, toml_value, world_seed

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "sweeps" / "smoke.toml"
PAPER = ROOT / "sweeps" / "paper_fig7.toml"
# columns that legitimately differ between two runs of the same trial
VOLATILE = {"wall_time_s", "real_time_factor", "worker", "finished_at", "attempts"}


def rows(db) -> dict[tuple[str, int], dict]:
    """Every row of a store, keyed by (config, trial), without the volatile columns and summary timings."""
    con = sqlite3.connect(str(db))
    con.row_factory = sqlite3.Row
    out = {}
    for r in con.execute("SELECT * FROM trials"):
        d = {k: r[k] for k in r.keys() if k not in VOLATILE}
        if d["summary_json"]:
            s = json.loads(d["summary_json"])
            s.pop("timing", None)
            d["summary_json"] = s
        key = (d["config"], d["trial"])
        assert key not in out
        out[key] = d
    con.close()
    return out


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ====================================================================== seeds
def test_seeds_common_random_numbers():
    assert world_seed(2017, 0) == int(np.random.SeedSequence([2017, 0]).generate_state(1)[0]) == 3478768089
    assert config_key("A4D20P3") == int.from_bytes(hashlib.sha256(b"A4D20P3").digest()[:8], "little")
    assert agent_seed(2017, 0, "A4D20P3") == int(
        np.random.SeedSequence([2017, 0, config_key("A4D20P3")]).generate_state(1)[0]) == 32343414
    # the world depends on (master, k) only; agents on the configuration too
    assert len({world_seed(2017, k) for k in range(500)}) == 500
    assert agent_seed(2017, 3, "A2Rand") != agent_seed(2017, 3, "A4Rand")
    assert agent_seed(2017, 3, "A2Rand") != agent_seed(2018, 3, "A2Rand")
    # plain ints that `cosim run --seed/--agent-seed` accept
    args = build_parser().parse_args(["run", "--seed", str(world_seed(1, 2)), "--agent-seed",
                                      str(agent_seed(1, 2, "x"))])
    assert args.seed == world_seed(1, 2)


def test_config_key_is_not_salted():
    code = "from cosim.study.sweep import config_key; print(config_key('A6D100P5'))"
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env=dict(os.environ, PYTHONHASHSEED=str(s))).stdout for s in (1, 2)}
    assert outs == {f"{config_key('A6D100P5')}\n"}


# ====================================================================== sweep files
def _paper_without_base(tmp_path) -> Path:
    text = "\n".join(line for line in PAPER.read_text().splitlines() if not line.startswith("base"))
    return write(tmp_path / "paper.toml", text)


def test_paper_design_expands_to_30_configurations(tmp_path):
    sw = load_sweep(_paper_without_base(tmp_path))
    names = [c.name for c in sw.configs]
    assert len(names) == 30 and len(set(names)) == 30
    assert names[:4] == ["A2D5P1", "A2D5P3", "A2D5P5", "A2D20P1"]
    assert {"A4D100P3", "A6D20P1", "A6D100P5", "A2Rand", "A4Rand", "A6Rand"} <= set(names)
    assert sw.trials == 120 and sw.seed == 2017 and sw.tasks() == 3600
    sc = sw.scenario("A4D20P3")
    assert (sc.agents.count, sc.comms.radius_frac, sc.comms.radius_m, sc.planner.horizon_edges) == (4, 0.2, None, 3)
    r = sw.scenario("A6Rand")
    assert (r.agents.count, r.planner.kind) == (6, "random")


@pytest.mark.skipif(not (ROOT / "scenarios" / "aguascalientes_paper.toml").exists(),
                    reason="scenarios/aguascalientes_paper.toml not written yet")
def test_paper_fig7_file_loads_with_its_base():
    sw = load_sweep(PAPER)
    assert len(sw.configs) == 30 and sw.base == (ROOT / "scenarios" / "aguascalientes_paper.toml").resolve()


def test_smoke_file():
    sw = load_sweep(SMOKE)
    assert sw.base is None and [c.name for c in sw.configs] == ["A2P3", "A2Rand"] and sw.trials == 4
    assert all(sw.scenario(c.name).sim.max_time_s <= 120 for c in sw.configs)


@pytest.mark.parametrize("body,key,msg", [
    ('trials = 2\nseed = 1\n[grid]\n"agents.count" = [0, 2]\n', "grid.agents.count", "at least 1"),
    ('trials = 2\nseed = 1\n[grid]\n"agents.cnt" = [1]\n', "grid.agents.cnt", "unknown key"),
    ('trials = 2\nseed = 1\n[grid]\n"agents.count" = 2\n', "grid.agents.count", "list"),
    ('trials = 2\nseed = 1\n[configs.X]\n"planner.kind" = "greedy"\n', "configs.X.planner.kind", "unknown planner 'greedy'"),
    ('trials = 0\nseed = 1\n[configs.X]\n', "trials", "at least 1"),
    ('trials = 2\n[configs.X]\n', "seed", "must be set"),
    ('trials = 2\nseed = -1\n[configs.X]\n', "seed", ">= 0"),
    ('trials = 2\nseed = 1\ntrails = 3\n[configs.X]\n', "trails", "unknown key"),
    ('trials = 2\nseed = 1\nbase = "nope.toml"\n[configs.X]\n', "base", "does not exist"),
    ('trials = 2\nseed = 1\n', None, "no configurations"),
    ('trials = 2\nseed = 1\n[grid]\n"agents.count" = [2]\n[configs.A2]\n', "configs.A2", "defined twice"),
    ('trials = 2\nseed = 1\n[configs."a b"]\n', "configs.a b", "name"),
    ('trials = 2\nseed = 1\ncross = true\n[configs.X]\n', "cross", "needs both"),
    ('trials = 2\nseed = 1\ncross = 1\n[configs.X]\n', "cross", "true or false"),
    ('trials = 2\nseed = 1\ncross = true\n[grid]\n"comms.fusion" = ["none", "nope"]\n[configs.X]\n"agents.count" = 2\n',
     "grid.comms.fusion", "nope"),
    ('trials = 2\nseed = 1\ncross = true\n[grid]\n"comms.fusion" = ["none"]\n[configs.X]\n"agents.count" = 0\n',
     "configs.X.agents.count", "at least 1"),
])
def test_sweep_file_errors_name_the_key(tmp_path, capsys, body, key, msg):
    f = write(tmp_path / "bad.toml", body)
    with pytest.raises(UserError) as ei:
        load_sweep(f)
    assert ei.value.key == key and msg in str(ei.value) and ei.value.file == str(f)
    assert cli_main(["sweep", str(f), "--db", str(tmp_path / "x.db")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0]
    assert not (tmp_path / "x.db").exists()


def test_cross_puts_every_configuration_at_every_grid_point(tmp_path):
    f = write(tmp_path / "c.toml", 'trials = 1\nseed = 4\ncross = true\n[set]\n"agents.count" = 3\n'
                                   '[grid]\n"target.max_speed_mps" = [0.2, 4.0]\n"comms.fusion" = ["none", "hellinger"]\n'
                                   '[configs.mi_ind]\n"planner.kind" = "mi"\n'
                                   '[configs.eig_seq]\n"planner.kind" = "eig"\n"planner.team" = "sequential"\n')
    sw = load_sweep(f)
    assert [c.name for c in sw.configs] == [f"{d}_{g}" for d in ("mi_ind", "eig_seq") for g in
                                            ("V0.2_none", "V0.2_hellinger",
                                             "V4_none", "V4_hellinger")]
    sc = sw.scenario("eig_seq_V4_hellinger")
    assert (sc.agents.count, sc.planner.kind, sc.planner.team, sc.target.max_speed_mps, sc.comms.fusion) == \
        (3, "eig", "sequential", 4.0, "hellinger")


def test_base_relative_to_sweep_file_and_nested_keys(tmp_path):
    (tmp_path / "scen").mkdir()
    write(tmp_path / "scen" / "base.toml", '[agents]\ncount = 3\n[sim]\nmax_time_s = 50.0\n')
    (tmp_path / "sw").mkdir()
    f = write(tmp_path / "sw" / "s.toml", 'base = "../scen/base.toml"\ntrials = 1\nseed = 4\n'
                                          '[configs.P5]\nplanner.horizon_edges = 5\n')  # unquoted dotted key
    sw = load_sweep(f)
    sc = sw.scenario("P5")
    assert sw.base == (tmp_path / "scen" / "base.toml").resolve()
    assert (sc.agents.count, sc.planner.horizon_edges, sc.sim.max_time_s) == (3, 5, 50.0)


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.integers(-10**12, 10**12), st.floats(allow_nan=False, allow_infinity=False),
                 st.booleans(), st.text(max_size=20),
                 st.lists(st.one_of(st.integers(-999, 999), st.floats(-1e6, 1e6)), max_size=4)))
def test_toml_value_round_trips_through_set(value):
    key, back = parse_override(f"a.b={toml_value(value)}")
    assert key == "a.b" and back == value and type(back) is type(value)


def test_show_command_builds_the_same_scenario(tmp_path):
    sw = load_sweep(_paper_without_base(tmp_path))
    for name, k in (("A4D20P3", 7), ("A2Rand", 0)):
        run_dir, argv = run_argv(sw, name, k)
        assert run_dir is None and argv[:2] == ["cosim", "run"]
        args = build_parser().parse_args(argv[1:])
        sc = load_scenario(args.scenario, args.overrides)
        assert sc.to_dict() == sw.scenario(name).to_dict()
        assert (args.seed, args.agent_seed) == (world_seed(2017, k), agent_seed(2017, k, name))
    with pytest.raises(UserError):
        run_argv(sw, "A4D20P3", 120)
    with pytest.raises(UserError):
        run_argv(sw, "A9Rand", 0)


def test_store_select_filters_by_config_and_status_and_orders(tmp_path):
    """The read API the tools use instead of SQL: chosen columns, one configuration, some statuses, sorted."""
    spec = [("A", 0, "captured", 30.0), ("A", 1, "censored", 120.0), ("A", 2, "captured", 12.5),
            ("A", 3, "failed", 4.0), ("B", 0, "captured", 7.0)]
    with ResultsStore(tmp_path / "s.db") as st:
        st.put_many([{"config": c, "trial": k, "status": s, "sim_time_s": t} for c, k, s, t in spec])
        assert st.select(["trial"], config="A", order_by="sim_time_s") == [(3,), (2,), (0,), (1,)]
        assert sorted(st.select(["config", "trial", "sim_time_s"], statuses=("captured", "censored"))) == \
            [("A", 0, 30.0), ("A", 1, 120.0), ("A", 2, 12.5), ("B", 0, 7.0)]
        assert st.select(["trial"], config="A", statuses=["failed"]) == [(3,)]
        assert st.select(["trial"], config="C") == []
        for bad in ({"columns": ["trial; DROP TABLE trials"]}, {"columns": []},
                    {"columns": ["trial"], "order_by": "sim_time_s DESC"}):
            with pytest.raises(ValueError):
                st.select(**bad)
        assert st.count() == 5


# ====================================================================== execution
@pytest.fixture(scope="module")
def local_db(tmp_path_factory):
    """sweeps/smoke.toml run locally with 2 worker processes."""
    db = tmp_path_factory.mktemp("local") / "smoke.db"
    assert cli_main(["sweep", str(SMOKE), "--db", str(db), "--workers", "2", "--quiet"]) == 0
    return db


def test_local_smoke_sweep(local_db):
    got = rows(local_db)
    assert sorted(got) == [(c, k) for c in ("A2P3", "A2Rand") for k in range(4)]
    for (c, k), r in got.items():
        assert r["status"] in ("captured", "censored") and r["error"] is None
        assert (r["master_seed"], r["world_seed"], r["agent_seed"]) == (7, world_seed(7, k), agent_seed(7, k, c))
        assert r["summary_json"]["seed"] == r["world_seed"] and r["summary_json"]["agent_seed"] == r["agent_seed"]
        assert r["max_time_s"] == 120.0 and r["code_version"]
        assert (r["acquisition_time_s"] is None) == (r["status"] == "censored")
    with ResultsStore(local_db, create=False) as store:
        meta = store.meta()
        assert meta["sweep_name"] == "smoke"
        assert meta["sweep_hash"] == hashlib.sha256(SMOKE.read_bytes()).hexdigest()
        assert [c["name"] for c in store.configs()] == ["A2P3", "A2Rand"]
    con = sqlite3.connect(str(local_db))
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_rerun_skips_finished_trials(local_db, capsys):
    before = sqlite3.connect(str(local_db)).execute("SELECT config, trial, finished_at FROM trials").fetchall()
    assert cli_main(["sweep", str(SMOKE), "--db", str(local_db)]) == 0
    assert "ran 0 trials (8 already stored)" in capsys.readouterr().err
    after = sqlite3.connect(str(local_db)).execute("SELECT config, trial, finished_at FROM trials").fetchall()
    assert sorted(before) == sorted(after)


def test_store_of_another_sweep_is_refused(local_db, tmp_path, capsys):
    other = write(tmp_path / "smoke.toml", SMOKE.read_text() + "\n# edited\n")
    assert cli_main(["sweep", str(other), "--db", str(local_db), "--quiet"]) == 2
    assert "--force" in capsys.readouterr().err
    db2 = tmp_path / "copy.db"
    src = sqlite3.connect(str(local_db))
    dst = sqlite3.connect(str(db2))
    src.backup(dst)
    src.close()
    dst.close()
    # --force: the same configurations and seeds, so nothing needs running
    assert cli_main(["sweep", str(other), "--db", str(db2), "--force"]) == 0
    assert "ran 0 trials" in capsys.readouterr().err
    assert rows(db2) == rows(local_db)


def test_export_csv_and_parquet(local_db, tmp_path):
    import csv

    import pyarrow.parquet as pq

    assert cli_main(["sweep", str(SMOKE), "--db", str(local_db), "--export", str(tmp_path / "o.csv"), "--quiet"]) == 0
    with open(tmp_path / "o.csv", newline="") as fh:
        data = list(csv.DictReader(fh))
    assert len(data) == 8 and data[0]["config"] == "A2P3" and "summary_json" in data[0]
    assert cli_main(["sweep", "--db", str(local_db), "--export", str(tmp_path / "o.parquet")]) == 0
    t = pq.read_table(tmp_path / "o.parquet")
    assert t.num_rows == 8 and t.column("world_seed").to_pylist()[0] == world_seed(7, 0)
    assert cli_main(["sweep", "--db", str(local_db), "--export", str(tmp_path / "o.xlsx")]) == 2


def test_dask_cluster_gives_identical_rows(local_db, tmp_path):
    from distributed import LocalCluster

    db = tmp_path / "dask.db"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cli_main(["sweep", str(SMOKE), "--db", str(db), "--scheduler", cluster.scheduler_address,
                         "--quiet"]) == 0
    assert rows(db) == rows(local_db)


def test_show_reproduces_a_row(local_db, tmp_path, capsys):
    assert cli_main(["sweep", str(SMOKE), "--show", "A2Rand", "2"]) == 0
    cmd = capsys.readouterr().out.strip()
    argv = shlex.split(cmd)
    assert argv[:2] == ["cosim", "run"] and "--agent-seed" in argv
    out = tmp_path / "summary.json"
    subprocess.run([sys.executable, "-m", "cosim.cli"] + argv[1:] + ["--summary", str(out), "--quiet"],
                   check=True, capture_output=True, timeout=120)
    mine = json.loads(out.read_text())
    mine.pop("timing")
    assert mine == rows(local_db)[("A2Rand", 2)]["summary_json"]


# ---------------------------------------------------------------------- failures
def test_trial_that_raises_is_stored_as_failed(tmp_path, capsys):
    write(tmp_path / "bogus.net.xml", "<net>this is not a SUMO network</net>\n")
    f = write(tmp_path / "fail.toml", 'trials = 2\nseed = 3\n[set]\n"sim.max_time_s" = 30.0\n'
                                      '[configs.Good]\n"agents.count" = 2\n'
                                      '[configs.Broken]\n"network.file" = "bogus.net.xml"\n')
    db = tmp_path / "fail.db"
    assert cli_main(["sweep", str(f), "--db", str(db), "--workers", "2", "--quiet"]) == 1
    assert "2 trials in the store failed" in capsys.readouterr().err
    got = rows(db)
    assert len(got) == 4
    for k in range(2):
        assert got[("Good", k)]["status"] in ("captured", "censored")
        bad = got[("Broken", k)]
        assert bad["status"] == "failed" and bad["error"]
        assert "bogus" in bad["error"] or "net" in bad["error"].lower()
    # the row's command points at the same broken network, relative to the sweep file
    run_dir, argv = run_argv(load_sweep(f), "Broken", 0)
    assert run_dir == str(tmp_path.resolve()) and "network.file=\"bogus.net.xml\"" in argv


def _crash_on_trial_2(task):
    """A task function whose worker process dies (like a segfault) on trial 2, every time."""
    if task["trial"] == 2:
        os._exit(7)
    return {"config": task["config"], "trial": task["trial"], "status": "captured", "attempts": task["attempts"],
            "pid": os.getpid()}


def test_dead_worker_is_replaced_and_its_trial_failed_after_one_retry():
    tasks = [{"config": "c", "trial": k, "master_seed": 0, "world_seed": k, "agent_seed": k,
              "scenario": Scenario()} for k in range(6)]
    got = []
    run_local(iter(tasks), got.append, workers=2, fn=_crash_on_trial_2)
    by_trial = {}
    for r in got:
        assert r["trial"] not in by_trial
        by_trial[r["trial"]] = r
    assert sorted(by_trial) == list(range(6))
    assert by_trial[2]["status"] == "failed" and "died" in by_trial[2]["error"] and by_trial[2]["attempts"] == 2
    assert all(by_trial[k]["status"] == "captured" for k in (0, 1, 3, 4, 5))


# ---------------------------------------------------------------------- kill -9 and resume
KILL_SWEEP = """name = "killme"
trials = 5
seed = 11
[set]
"sim.max_time_s" = 40.0
"network.name" = "grid10"
[configs.A2P3]
"planner.horizon_edges" = 3
[configs.A2Rand]
"planner.kind" = "random"
"""


def _count(db) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1)
        try:
            return con.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


@pytest.fixture(scope="module")
def kill_ref(tmp_path_factory) -> tuple[Path, dict]:
    """KILL_SWEEP's file and the rows of its uninterrupted local run (two workers): what a killed sweep must end
    with, whoever killed it."""
    d = tmp_path_factory.mktemp("kill")
    f = write(d / "kill.toml", KILL_SWEEP)
    ref = d / "ref.db"
    assert cli_main(["sweep", str(f), "--db", str(ref), "--workers", "2", "--quiet"]) == 0
    got = rows(ref)
    assert len(got) == 10
    return f, got


def test_sigkill_then_rerun_equals_uninterrupted_run(kill_ref, tmp_path):
    f, ref_rows = kill_ref
    db = tmp_path / "killed.db"
    cmd = [sys.executable, "-m", "cosim.cli", "sweep", str(f), "--db", str(db), "--workers", "2", "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while _count(db) < 3 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the client and its worker processes, mid-run
        proc.wait(30)
    partial = _count(db)
    assert 3 <= partial < 10, f"sweep was not killed mid-run ({partial} rows)"
    assert proc.returncode == -signal.SIGKILL
    assert cli_main(["sweep", str(f), "--db", str(db), "--workers", "2", "--quiet"]) == 0
    assert rows(db) == ref_rows


def test_dask_worker_killed_mid_sweep_is_retried_and_the_sweep_completes(kill_ref, tmp_path):
    """SIGKILL one Dask worker process while trials run: the nanny restarts it, the scheduler runs the
    lost trial again elsewhere, and every row equals an uninterrupted local run."""
    import dask
    from distributed import Client, LocalCluster

    f, ref_rows = kill_ref
    db = tmp_path / "dask_killed.db"
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address=None) as cluster, Client(cluster) as client:
        cmd = [sys.executable, "-m", "cosim.cli", "sweep", str(f), "--db", str(db), "--scheduler",
               cluster.scheduler_address, "--quiet"]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while _count(db) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        pids = client.run(os.getpid)
        os.kill(sorted(pids.values())[0], signal.SIGKILL)  # one worker process dies mid-run
        at_kill = _count(db)
        _, err = proc.communicate(timeout=300)
    assert 2 <= at_kill < 10, f"the worker was not killed mid-sweep ({at_kill} rows)"
    assert proc.returncode == 0, err
    assert rows(db) == ref_rows


LONG_SWEEP = """name = "long"
trials = 40
seed = 3
[set]
"sim.max_time_s" = 900.0
"camera.enabled" = false
[configs.A2P3]
"planner.horizon_edges" = 3
"""


def _sigint_sweep(f: Path, db: Path, how: str, out: dict) -> None:
    """Start ``cosim sweep`` (two workers) as ``how`` says, SIGINT it once both workers run, and note in ``out``
    its exit code, how many processes it had started and which of them still run after it ended."""
    from procs import Watch, descendants, wait_gone

    cmd = [sys.executable, "-m", "cosim.cli", "sweep", str(f), "--db", str(db), "--workers", "2", "--quiet"]
    if how == "background":  # as `cosim sweep ... &` in a script: bash starts it with SIGINT ignored
        proc = subprocess.Popen(["bash", "-c", shlex.join(cmd) + " & echo $!; wait $!"], stdout=subprocess.PIPE,
                                text=True, start_new_session=True)
        pid = int(proc.stdout.readline())
    else:  # a terminal's Ctrl-C: SIGINT to the whole process group
        proc = subprocess.Popen(cmd, start_new_session=True)
        pid = proc.pid
    watch = Watch()
    watch.add(pid)
    try:
        deadline = time.monotonic() + 120
        while len(descendants(pid)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # the workers are importing cosim or running their first trials
        out["before"] = len(watch.of(pid))
        if how == "background":
            os.kill(pid, signal.SIGINT)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        out["code"] = proc.wait(60)
    except subprocess.TimeoutExpired:
        out["code"] = "still running 60 s after the SIGINT"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        watch.stop()
    out["left"] = wait_gone(watch.of(pid))


def test_sigint_stops_a_sweep_and_its_workers_in_the_background_and_from_a_terminal(tmp_path):
    """``cosim sweep ... &`` in a script (bash starts it with SIGINT ignored: Python then installed no handler,
    and kill -INT let it run to the end) now stops on kill -INT, exit 130; a Ctrl-C to the process group still
    does. Either way no worker process outlives it, and no row is stored for the interrupted trials."""
    import threading

    f = write(tmp_path / "long.toml", LONG_SWEEP)
    results = {"background": {}, "terminal": {}}
    threads = [threading.Thread(target=_sigint_sweep, args=(f, tmp_path / f"{how}.db", how, results[how]))
               for how in results]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for how, r in results.items():
        assert r["code"] == 130 and r["before"] >= 2 and not r["left"], (how, r)
        assert _count(tmp_path / f"{how}.db") < 40


def test_one_worker_gives_the_same_rows_as_two(local_db, tmp_path):
    db = tmp_path / "one.db"
    assert cli_main(["sweep", str(SMOKE), "--db", str(db), "--workers", "1", "--quiet"]) == 0
    assert rows(db) == rows(local_db)


def test_trial_timeout_is_recorded(tmp_path):
    f = write(tmp_path / "slow.toml", 'trials = 2\nseed = 5\n[set]\n"sim.max_time_s" = 3600.0\n'
                                      '"network.name" = "grid10"\n[configs.A2P3]\n"planner.horizon_edges" = 3\n')
    db = tmp_path / "slow.db"
    assert cli_main(["sweep", str(f), "--db", str(db), "--workers", "1", "--trial-timeout", "0.001", "--quiet"]) == 0
    got = rows(db)
    assert len(got) == 2
    for r in got.values():
        if r["status"] != "captured":  # a capture within the first check interval is possible
            assert r["status"] == "timeout" and r["sim_time_s"] < 3600.0


def test_report_on_the_smoke_store(local_db, tmp_path):
    out = tmp_path / "report"
    assert cli_main(["report", str(local_db), "--out", str(out)]) == 0
    assert (out / "fig7_boxes.png").read_bytes().startswith(b"\x89PNG")
    assert (out / "fig8_wilcoxon.png").stat().st_size > 1000
    md = (out / "report.md").read_text()
    assert "| A2P3 | 4 |" in md and "| A2Rand | 4 |" in md


def test_report_trajectories_rerun_the_slowest_trials(local_db, tmp_path):
    out = tmp_path / "report"
    assert cli_main(["report", str(local_db), "--out", str(out), "--trajectories", "1"]) == 0
    got = rows(local_db)
    for c in ("A2P3", "A2Rand"):
        trials = {k: r for (cc, k), r in got.items() if cc == c}
        slowest = max(trials, key=lambda k: (trials[k]["status"] == "censored", trials[k]["acquisition_time_s"] or 0))
        figs = list((out / "trajectories").glob(f"{c}_trial*.png"))
        assert [f.name for f in figs] == [f"{c}_trial{slowest}.png"]
        assert figs[0].read_bytes().startswith(b"\x89PNG") and figs[0].stat().st_size > 20_000
    assert cli_main(["report", str(local_db), "--trajectories", "1"]) == 2  # needs --out


def test_every_sweep_file_in_the_repository_loads():
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        sw = load_sweep(path)
        assert sw.configs and sw.trials > 0, path


def test_set_overrides_every_configuration_and_is_part_of_the_identity(tmp_path, capsys):
    sw = load_sweep(SMOKE, ["network.name=grid6", "sim.max_time_s=30"])
    for c in sw.configs:
        sc = sw.scenario(c.name)
        assert sc.network.name == "grid6" and sc.sim.max_time_s == 30.0
    assert sw.file_hash != load_sweep(SMOKE).file_hash
    # --show reproduces the row with the override
    assert cli_main(["sweep", str(SMOKE), "--set", "network.name=grid6", "--show", "A2P3", "0"]) == 0
    assert 'network.name="grid6"' in capsys.readouterr().out
    db = tmp_path / "s.db"
    assert cli_main(["sweep", str(SMOKE), "--db", str(db), "--set", "sim.max_time_s=5", "--workers", "1",
                     "--quiet"]) == 0
    assert all(r["max_time_s"] == 5.0 for r in rows(db).values())
    # the same store without the override is another sweep: refused
    assert cli_main(["sweep", str(SMOKE), "--db", str(db), "--quiet"]) == 2
    assert "--force" in capsys.readouterr().err
    assert cli_main(["sweep", str(SMOKE), "--set", "nosuch.key=1", "--db", str(tmp_path / "x.db")]) == 2
