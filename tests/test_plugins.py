"""Plug-ins given as ``module:attr`` (a planner and a fusion rule with ``Settings`` of their own, an observer),
written as a user writes them in a folder of their own outside the repository and run from there: ``cosim run``,
``cosim sweep`` on local worker processes and on a Dask cluster, and the PettingZoo env give the same trials; a
worker that cannot import a plug-in stops the sweep with one line and the store records nothing for it.
Real trials, real processes, a real (local) Dask cluster; nothing is mocked."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
from pathlib import Path

import pytest

from cosim.study.sweep import agent_seed, world_seed

PLUGIN = '''\
"""A user's plug-ins: a planner and a fusion rule with settings of their own, and an observer."""
import json
import os
from dataclasses import dataclass

import numpy as np

import cosim
from cosim.belief.rules import Hellinger

OUT = {out!r}


class PeakMass(cosim.Planner):
    @dataclass(frozen=True)
    class Settings:
        kappa_weight: float = 10.0

        def problems(self):
            if self.kappa_weight < 0:
                yield "kappa_weight", f"must be >= 0, got {{self.kappa_weight:g}}"

    def plan(self, view):
        out = self.net.out_edges(view.node)
        score = view.pmf[out] - self.ctx.settings.kappa_weight * view.kappa[out]
        best = np.flatnonzero(score >= score.max() - 1e-12)
        return out[[best[int(self.rng.integers(len(best)))]]].astype(np.int32)


class Tagged(Hellinger):
    @dataclass(frozen=True)
    class Settings:
        tag: str = "none"


class Frames(cosim.Observer):
    def __init__(self):
        self.frames = 0

    def on_camera(self, sim, frame):
        self.frames += 1

    def on_end(self, sim, summary):
        with open(os.path.join(OUT, f"{{sim.seed}}-{{sim.agent_seed}}-{{os.getpid()}}.json"), "w") as f:
            json.dump({{"frames": self.frames, "tag": sim.scenario.comms.settings.tag}}, f)
'''

SWEEP = """name = "plugins"
trials = 2
seed = 3
[set]
"sim.max_time_s" = 30.0
"planner.kind" = "{mod}:PeakMass"
"planner.kappa_weight" = 5.0
"comms.fusion" = "{mod}:Tagged"
"comms.tag" = "t38"
[configs.Peak]
"agents.count" = 2
"""


def _user_folder(tmp_path: Path, mod: str, body: str = PLUGIN) -> tuple[Path, Path]:
    """A user's folder outside the repository: the plug-in module at its top, the sweep file in ``sweeps/`` (so
    the module is found in the folder the commands run in, not beside the sweep file); and the observer's
    output folder."""
    user, out = tmp_path / "user", tmp_path / "obs"
    (user / "sweeps").mkdir(parents=True)
    out.mkdir()
    (user / f"{mod}.py").write_text(body.format(out=str(out)))
    (user / "sweeps" / "plugins.toml").write_text(SWEEP.format(mod=mod))
    return user, out


def _rows(db: Path) -> dict[int, dict]:
    con = sqlite3.connect(db)
    try:
        got = con.execute("SELECT trial, status, error, summary_json FROM trials").fetchall()
    finally:
        con.close()
    out = {}
    for trial, status, error, sj in got:
        s = json.loads(sj) if sj else None
        if s:
            s.pop("timing")
        out[trial] = {"status": status, "error": error, "summary": s}
    return out


def _observed(out: Path) -> list[dict]:
    """What the observer wrote (one file per trial), and the folder emptied for the next command."""
    got = [json.loads(p.read_text()) for p in sorted(out.iterdir())]
    for p in out.iterdir():
        p.unlink()
    return got


@pytest.fixture(scope="module")
def dask_cluster():
    """One local Dask worker process (the cluster's processes are its own, not the commands')."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        yield cluster.scheduler_address


def test_plugins_with_settings_run_alike_in_run_sweep_dask_and_the_env(tmp_path, dask_cluster, monkeypatch, capsys):
    """The commands run in this process (as cosim does from the user's folder: ``main``), their workers are
    processes of their own: spawned ones, and the Dask worker, which runs in another folder."""
    from cosim.cli.main import main

    mod = "t38_user_plugins"
    user, out = _user_folder(tmp_path, mod)
    monkeypatch.chdir(user)
    sweep = str(Path("sweeps") / "plugins.toml")
    # the local sweep (spawned workers: they unpickle the plug-ins' Settings instances)
    assert main(["sweep", sweep, "--db", "local.db", "--workers", "1", "--quiet", "--observer", f"{mod}:Frames"]) == 0
    local = _rows(user / "local.db")
    assert sorted(local) == [0, 1] and {v["status"] for v in local.values()} == {"captured", "censored"}, local
    conf = local[0]["summary"]["config"]
    assert conf["planner"]["kappa_weight"] == 5.0 and conf["comms"]["tag"] == "t38"
    seen = _observed(out)
    assert len(seen) == 2 and all(o["frames"] > 10 and o["tag"] == "t38" for o in seen), seen
    # the same two trials on a Dask worker: the module reaches it through Dask's UploadFile (the worker runs in
    # another folder, and the sweep file's folder does not hold the module)
    assert main(["sweep", sweep, "--db", "dask.db", "--scheduler", dask_cluster, "--quiet", "--observer",
                 f"{mod}:Frames"]) == 0
    assert _rows(user / "dask.db") == local
    assert sorted(map(json.dumps, _observed(out))) == sorted(map(json.dumps, seen))
    # cosim run of trial 1 with the same seeds and keys gives the sweep's row
    k = 1
    over = [f"planner.kind={mod}:PeakMass", "planner.kappa_weight=5.0", f"comms.fusion={mod}:Tagged",
            'comms.tag="t38"', "sim.max_time_s=30.0"]
    assert main(["run", "--seed", str(world_seed(3, k)), "--agent-seed", str(agent_seed(3, k, "Peak")),
                 *[a for o in over for a in ("--set", o)], "--quiet", "--observer", f"{mod}:Frames",
                 "--summary", "run.json"]) == 0
    capsys.readouterr()
    mine = json.loads((user / "run.json").read_text())
    ref = local[k]["summary"]
    assert (mine["status"], mine["acquisition_time_s"]) == (ref["status"], ref["acquisition_time_s"])
    assert [a["distance_m"] for a in mine["agents"]] == [a["distance_m"] for a in ref["agents"]]
    assert len(_observed(out)) == 1
    # the env, with the scenario's own planner
    pytest.importorskip("pettingzoo")
    from cosim.env import PlannerPolicy, parallel_env

    env = parallel_env(None, overrides=over)
    env.reset(seed=world_seed(3, k), options={"agent_seed": agent_seed(3, k, "Peak")})
    policy = PlannerPolicy(env)
    while env.agents:
        env.step(policy())
    s = env.sim.summary()
    env.close()
    assert (s["status"], s["acquisition_time_s"]) == (ref["status"], ref["acquisition_time_s"])
    assert [a["distance_m"] for a in s["agents"]] == [a["distance_m"] for a in ref["agents"]]


def test_a_worker_that_cannot_import_a_plugin_stops_the_sweep_in_one_line(tmp_path, dask_cluster, monkeypatch,
                                                                          capsys):
    """On Dask: the plug-in imports a helper that only this process's path holds (a package installed on the
    client alone): exit 2, one line naming the module and the fix, nothing stored. Locally: the plug-in's
    folder is gone by the time the worker imports it (the client had imported it): the executor raises one
    UserError naming the module, and no record reaches the store's callback."""
    import cosim
    from cosim.cli.main import main
    from cosim.common.errors import UserError
    from cosim.study.executors import run_local

    mod = "t38_needs_helper"
    helper = tmp_path / "client_only"
    helper.mkdir()
    (helper / "t38_client_only_helper.py").write_text("WEIGHT = 5.0\n")
    user, _ = _user_folder(tmp_path, mod, PLUGIN.replace("import cosim\n", "import cosim\nimport t38_client_only_helper\n"))
    monkeypatch.chdir(user)
    monkeypatch.syspath_prepend(str(helper))
    assert main(["sweep", str(Path("sweeps") / "plugins.toml"), "--db", "dask.db", "--scheduler", dask_cluster,
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cosim: error: "), err
    assert f"'{mod}'" in err and "No module named 't38_client_only_helper'" in err
    assert "pip install" in err and "PYTHONPATH" in err
    assert sqlite3.connect(user / "dask.db").execute("SELECT COUNT(*) FROM trials").fetchone()[0] == 0

    (user / "t38_moved.py").write_text(PLUGIN.format(out=str(tmp_path)))
    sc = cosim.load_scenario(None, ['planner.kind="t38_moved:PeakMass"', "sim.max_time_s=5"])
    monkeypatch.chdir(tmp_path)
    shutil.move(user, tmp_path / "elsewhere")
    from procs import descendants, wait_gone

    got, before = [], descendants(os.getpid())
    with pytest.raises(UserError) as exc:
        run_local(iter([{"config": "c", "trial": k, "master_seed": 0, "world_seed": k, "agent_seed": k,
                         "scenario": sc} for k in range(3)]), got.append, workers=1)
    line = str(exc.value)
    assert got == [] and "\n" not in line, (got, line)
    def tracker(pid: int) -> bool:  # multiprocessing's resource tracker lives as long as this process
        try:
            return b"resource_tracker" in Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            return False

    started = {pid: t for pid, t in descendants(os.getpid()).items() if pid not in before and not tracker(pid)}
    assert not wait_gone(started), "the executor left worker processes running"
    assert line.startswith("planner.kind: a worker (") and "'t38_moved'" in line, line
    assert "No module named 't38_moved'" in line and "PYTHONPATH" in line
