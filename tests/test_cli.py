"""The command line: the default run, result lines, and user errors (exit 2, key named, no traceback)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def cosim(*args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, env=os.environ.copy())


def test_default_run_from_any_folder(tmp_path):
    """`cosim run` with no scenario works outside the repository (built-in lab grid, cached net)."""
    summary = tmp_path / "a" / "b" / "s.json"
    proc = cosim("run", "--seed", "2", "--summary", str(summary), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Captured" in proc.stdout or "Not captured" in proc.stdout
    assert "real time" in proc.stdout
    s = json.loads(summary.read_text())
    assert s["scenario"] == "lab_grid" and s["config"]["network"]["name"] == "lab_grid"
    assert s["status"] in ("captured", "censored") and s["seed"] == 2
    assert s["steps"] == round(s["sim_time_s"] / 0.05) > 0 and s["timing"]["real_time_factor"] > 0
    assert (s["acquisition_time_s"] == s["sim_time_s"]) == (s["status"] == "captured")
    assert not list(summary.parent.glob("*.part"))
    assert not proc.stdout.lower().count("warning")  # libsumo's pyarrow notice is not on stdout


@pytest.mark.parametrize("override,key", [
    ("camera.alpha=0.9", "camera.alpha"),
    ("camera.beta=-0.1", "camera.beta"),
    ("agents.count=0", "agents.count"),
    ("agents.speed_mps=-3", "agents.speed_mps"),
    ("comms.radius_m=-1", "comms.radius_m"),
    ("planner.horizon_edges=0", "planner.horizon_edges"),
    ("planner.kind=greedy", "planner.kind"),
    ("camera.rate_hz=3", "camera.rate_hz"),
    ("comms.rate_hz=7", "comms.rate_hz"),
    ("comms.loss_prob=1.5", "comms.loss_prob"),
    ("filter.particles=0", "filter.particles"),
    ("sim.dt=0", "sim.dt"),
    ("agents.count=two", "agents.count"),
    ("agents.colour=red", "agents.colour"),
    ("network.file=/nonexistent/x.net.xml", "network.file"),
    ("network.name=nowhere_city", "network.name"),
    ("target.behaviour=wander", "target.behaviour"),
    ("filter.motion=straight_on", "filter.motion"),
    ("filter.turn_model_routes=0", "filter.turn_model_routes"),
    ("filter.destinations_max=0", "filter.destinations_max"),
])
def test_bad_values_exit_2_naming_the_key(override, key, capsys):
    code = main(["run", "--set", override, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert key in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_bad_scenario_file_names_file_and_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[camera]\nalpha = "high"\n')
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "camera.alpha" in err
    bad.write_text("[camera\nalpha = 1\n")
    assert main(["run", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_missing_network_says_how_to_import(capsys):
    assert main(["run", "--set", "network.name=aguascalientes_centro_missing"]) == 2
    assert "cosim import-osm" in capsys.readouterr().err


def test_output_folder_blocked_by_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["run", "--summary", str(tmp_path / "file" / "s.json"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "a file stands in its way" in err
    assert main(["run", "--rrd", str(tmp_path / "file" / "r.rrd"), "--quiet"]) == 2


def test_scenario_files_in_repo_are_valid():
    """Every scenario file loads, under its own name, and its resolved form (the summary's config) loads back to
    itself; every sweep file's configurations load too."""
    import tomllib

    from cosim.config.scenario import build_scenario, load_scenario
    from cosim.study.sweep import load_sweep

    paths = sorted((ROOT / "scenarios").glob("*.toml"))
    assert len(paths) >= 6
    for path in paths:
        sc = load_scenario(path)
        assert sc.name == tomllib.loads(path.read_text()).get("name", path.stem)
        d = sc.to_dict()
        assert build_scenario(d, base_dir=sc.base_dir).to_dict() == d, path
    for path in sorted((ROOT / "sweeps").glob("*.toml")):
        sw = load_sweep(path)
        assert sw.configs and all(sw.scenario(c.name).sim.max_time_s > 0 for c in sw.configs), path


def test_paper_sim_grid_scenario_values():
    from cosim.planning.mi import c_opt
    from cosim.config.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / "paper_sim_grid.toml")
    assert (sc.camera.alpha, sc.camera.beta) == (0.01, 0.05)
    assert c_opt(sc.camera.alpha, sc.camera.beta) == pytest.approx(0.481, abs=5e-4)
    assert sc.agents.count == 4 and sc.agents.speed_mps == 10.0 and sc.target.max_speed_mps == 4.0
    assert sc.comms.radius_frac == 1.0 and sc.planner.horizon_edges == 3 and sc.filter.particles == 4000


@pytest.mark.skipif(bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")),
                    reason="a display is available: the viewer would start")
def test_spawn_without_a_display_is_a_clear_error(tmp_path):
    rrd = tmp_path / "live.rrd"
    proc = cosim("run", "--spawn", "--rrd", str(rrd), "--set", "sim.max_time_s=5", "--quiet", timeout=120)
    assert proc.returncode == 2
    assert "cosim: error: --spawn: " in proc.stderr and "--serve-web" in proc.stderr and "--rrd FILE" in proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr  # one line: no viewer's windowing errors before it
    assert list(tmp_path.iterdir()) == []  # no recording, no .part left behind


def test_rough_edges_a_new_user_met(tmp_path, capsys, monkeypatch):
    """Negative seeds are the user's error; a scenario without a name is named after its file; a missing
    network names the scenario file; a bad --set of a sweep is blamed on the command line; a failed
    report leaves no folder; the result line says "localized" only when it happened. (In this process: the
    command's own code, without an interpreter start per command.)"""
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--seed", "-1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--seed" in err and err.count("\n") == 1
    f = tmp_path / "mine.toml"
    f.write_text('[network]\nname = "grid6"\n[sim]\nmax_time_s = 3.0\n')
    assert main(["run", str(f)]) == 0
    out, err = capsys.readouterr()
    assert "cosim run: mine on grid6" in err and "never localized" not in out
    g = tmp_path / "nonet.toml"
    g.write_text('[network]\nname = "nosuchnet"\n')
    assert main(["run", str(g), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "nonet.toml" in err and "network.name" in err
    assert main(["sweep", str(ROOT / "sweeps" / "smoke.toml"), "--db", str(tmp_path / "s.db"), "--set",
                 "agents.count=0", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--set agents.count=0" in err and "smoke.toml" not in err
    from cosim.study.store import ResultsStore

    with ResultsStore(tmp_path / "empty.db"):
        pass
    assert main(["report", str(tmp_path / "empty.db"), "--out", str(tmp_path / "rep")]) == 2
    assert not (tmp_path / "rep").exists()


def test_figure_of_a_trial(tmp_path):
    """--figure draws the trial's map, tracks and detections; the trace holds a row per camera frame."""
    fig = tmp_path / "out" / "trial.png"
    r = cosim("run", "--seed", "7", "--set", "sim.max_time_s=40", "--figure", str(fig), "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and fig.stat().st_size > 20_000
    assert f"cosim run: wrote {fig} (figure)" in r.stderr  # it says where
    assert [p.name for p in fig.parent.iterdir()] == ["trial.png"]  # no temporary file left
    bad = cosim("run", "--figure", str(tmp_path / "trial.gif"), "--quiet", cwd=tmp_path)
    assert bad.returncode == 2 and "--figure" in bad.stderr

    import cosim as api
    from cosim.report.trajectory import TrajectoryTrace

    trace = TrajectoryTrace()
    s = api.run_trial(api.load_scenario(None, ["sim.max_time_s=40"]), 7, observers=[trace])
    assert len(trace.target) == len(trace.uavs) == 1 + int(round(s["sim_time_s"] * 4))
    assert s["status"] == "captured" and s["captured_by"] in {u for u, _, _ in trace.true_hits}


def test_trace_file_and_cosim_plot(tmp_path, capsys):
    """--trace writes the per-frame trace; cosim plot draws it (with the final belief); a trace read back is
    the trace written."""
    from cosim.report.trajectory import TrajectoryTrace

    tr = tmp_path / "trial.npz"
    r = cosim("run", "--seed", "7", "--set", "sim.max_time_s=40", "--trace", str(tr), "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    back = TrajectoryTrace.load(tr)
    s = back.summary
    assert s["status"] == "captured" and len(back.t) == len(back.uavs) == 1 + int(round(s["sim_time_s"] * 4))
    last = len(back.t) - 1  # the acquisition frame: the capturing UAV's detection is a true one
    assert back.t[-1] == s["acquisition_time_s"]
    assert s["captured_by"] in {h[1] for h, ok in zip(back.hits, back.hit_true) if ok and h[0] == last}
    assert back.final_pmf.shape[0] > 0 and abs(back.final_pmf.sum() - 1.0) < 1e-9
    for fig, extra in ((tmp_path / "a.png", []), (tmp_path / "b.svg", ["--belief"])):
        assert main(["plot", str(tr), "--out", str(fig), *extra]) == 0
        assert fig.stat().st_size > 20_000
    assert "final belief" in (tmp_path / "b.svg").read_text()  # the colour bar of --belief
    capsys.readouterr()
    for args, key in ((["plot", str(tmp_path / "none.npz"), "--out", str(tmp_path / "x.png")], "TRACE"),
                      (["plot", str(tr), "--out", str(tmp_path / "x.gif")], "--out"),
                      (["run", "--trace", str(tmp_path / "t.json"), "--quiet"], "--trace")):
        assert main(args) == 2
        err = capsys.readouterr().err
        assert key in err and err.count("\n") == 1, err


def test_messages_name_the_user_s_file_in_one_line(tmp_path, capsys, lab_net):
    """Outputs that cannot be written are exit 2 at once, naming the user's path and option (not a temporary
    .part file, not after the trial); cosim plot on something that is not a trace says so (not numpy's pickle
    advice); an unknown network suggests a recipe only where there is one; a broken net file is the one line
    on stderr (no header before it)."""
    for key, path in (("--rrd", "/proc/x.rrd"), ("--summary", "/proc/x.json"), ("--figure", "/proc/x.png"),
                      ("--trace", "/proc/x.npz")):
        assert main(["run", key, path, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"{path}: {key}: cannot create a file in /proc" in err and ".part" not in err, err
        assert err.count("\n") == 1, err
    notes = tmp_path / "notes.txt"
    notes.write_text("not a trace")
    for f in (notes, tmp_path / "trial.rrd"):
        f.write_bytes(notes.read_bytes())
        assert main(["plot", str(f), "--out", str(tmp_path / "x.png")]) == 2
        err = capsys.readouterr().err
        assert f"{f}: TRACE: not a cosim trace" in err and "pickle" not in err and err.count("\n") == 1, err
    assert main(["run", "--set", "network.name=nowhere_city", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--recipe" not in err and "--osm FILE --name nowhere_city" in err and "lab_grid" in err, err
    assert main(["run", "--set", "network.name=dallas_downtown", "--quiet"]) == 2  # a recipe, not imported
    err = capsys.readouterr().err
    recipe = err.split("--recipe ", 1)[1].split("`", 1)[0]
    assert Path(recipe).is_file() and recipe.endswith("networks/dallas_downtown.toml"), err
    broken = tmp_path / "broken.net.xml"
    broken.write_text(lab_net.path.read_text()[:3000])
    (tmp_path / "broken.toml").write_text('[network]\nfile = "broken.net.xml"\n')
    assert main(["run", str(tmp_path / "broken.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cosim: error: {broken}: not a readable SUMO network") and err.count("\n") == 1, err


def test_warmup_compiles_the_kernels(tmp_path):
    """In a fresh process no kernel is compiled; after cosim warmup the loop's and the eig planner's are
    (compiled, or loaded from numba's cache), and it says which; it announces a compile only when numba
    compiles (a cache miss), not when everything loads from the cache (it used to say "compiling ... ~40 s",
    then "ready in 1.3 s")."""
    code = """
import numba
from cosim.belief import particles
from cosim.planning import eig
from cosim.world import buildings
ks = [particles.frame, eig.search, eig.lookahead_positions, buildings.sight_clear]
assert not any(k.signatures for k in ks)
from cosim.cli.main import main
assert main(["warmup"]) == 0
print([len(k.signatures) for k in ks])
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env=os.environ.copy(), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = re.search(r"kernels ready in [\d.]+ s \((?:(\d+) compiled and cached for later runs, \d+|all \d+) loaded "
                  r"from numba's cache\)", proc.stdout)
    assert m, proc.stdout
    assert ("compiling kernels" in proc.stderr) == bool(m.group(1)), (proc.stderr, proc.stdout)
    assert all(n >= 1 for n in eval(proc.stdout.strip().splitlines()[-1]))


def test_planner_plugin_from_the_current_folder(tmp_path, monkeypatch, capsys):
    """``cosim run --set planner.kind=maxmass:MaxMass`` run (with the installed ``cosim`` command, whose
    sys.path holds its own folder) from the folder of maxmass.py finds it, with no PYTHONPATH. The module is
    the multi-edge example of docs/api.md: the trial plans with it from the start, and an invalid path would
    fail the trial (exit 1). A module that is nowhere is exit 2 naming the folders looked in."""
    doc = (ROOT / "docs" / "api.md").read_text()
    at = doc.index("class MaxMass(cosim.Planner)")
    code = doc[doc.rindex("```python\n", 0, at) + len("```python\n"):doc.index("```", at)]
    (tmp_path / "maxmass.py").write_text(code)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([str(Path(sys.executable).with_name("cosim")), "run", "--set", "planner.kind=maxmass:MaxMass",
                        "--set", "sim.max_time_s=10", "--quiet"], capture_output=True, text=True, cwd=tmp_path,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--set", "planner.kind=nomodule:X", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "cannot import module 'nomodule'" in err and str(tmp_path) in err and err.count("\n") == 1, err


def test_compile_notice_speaks_only_when_numba_compiles(capsys):
    """The notice of cosim run and cosim warmup comes when numba compiles one of cosim's kernels (a cache
    miss), not before, and once."""
    import time
    import types

    import numba

    from cosim.cli.run import CompileNotice

    mod = types.ModuleType("cosim._notice_test")  # a kernel of a cosim module, compiled at its first call
    mod.kernel = numba.njit(lambda x: x + 1)
    sys.modules[mod.__name__] = mod
    try:
        notice = CompileNotice("NOTICE: compiling", period_s=0.02)
        time.sleep(0.1)
        assert "NOTICE" not in capsys.readouterr().err
        assert mod.kernel(1) == 2
        err, t0 = "", time.monotonic()
        while "NOTICE" not in err and time.monotonic() - t0 < 10.0:
            time.sleep(0.02)
            err += capsys.readouterr().err
        assert mod.kernel(2) == 3
        time.sleep(0.1)
        notice.cancel()
        assert (err + capsys.readouterr().err).count("NOTICE: compiling") == 1
    finally:
        del sys.modules[mod.__name__]


def test_help_has_a_description_and_a_line_for_every_option(capsys, tmp_path):
    """Every command has a description and every option a help line; the top-level description is plain text
    (no reStructuredText back-quotes); sweep's usage shows which forms need the sweep file; no error repeats
    its option ("--db: --db is required")."""
    import argparse

    from cosim.cli.main import build_parser
    from cosim.study.store import ResultsStore

    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, sub in subs.items():
        assert sub.description, name
        for action in sub._actions:
            assert action.help, (name, action.option_strings or action.dest)
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "UAVs search a SUMO city" in out, out
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    out = capsys.readouterr().out
    assert "cosim sweep SWEEP.toml --db DB" in out and "cosim sweep SWEEP.toml --show CONFIG K" in out, out
    with ResultsStore(tmp_path / "empty.db"):
        pass
    for argv in (["sweep"], ["sweep", "--show", "A", "0"], ["report", str(tmp_path / "empty.db"), "--trajectories", "1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("cosim: error: ") and not re.search(r"(--[\w-]+): \1\b", err), err


def test_the_result_line_says_what_each_time_and_the_factor_are(tmp_path, capsys):
    """The result line splits the wall time into start-up and loop and says what the real-time factor measures
    (simulated seconds per wall second of the loop, the summary's own numbers); a start-up that compiled kernels
    says so; a failed trial has no factor."""
    from cosim.engine import format_result

    s_file = tmp_path / "s.json"
    assert main(["run", "--set", "sim.max_time_s=5", "--quiet", "--summary", str(s_file)]) == 0
    line = capsys.readouterr().out.strip()
    s = json.loads(s_file.read_text())
    tm = s["timing"]
    assert f"in {tm['wall_time_s']:.2f} s wall: start-up {tm['startup_s']:.2f} s" in line, line
    assert (f"the loop {tm['loop_wall_time_s']:.2f} s at {tm['real_time_factor']:,.0f}x real time (simulated "
            "seconds per wall second of the loop)") in line, line
    assert "compiling" not in format_result(s, compiled_kernels=0)
    assert "start-up" in format_result(s) and ", including compiling 3 kernels (cached" in format_result(s, compiled_kernels=3)
    assert "compiling 1 kernel (" in format_result(s, compiled_kernels=1)
    failed = dict(s, status="failed", error="ValueError: x", timing={"wall_time_s": 0.5, "startup_s": None,
                                                                      "real_time_factor": None})
    assert "real time" not in format_result(failed) and format_result(failed).endswith("in 0.50 s wall.")


def test_an_unknown_option_is_said_by_its_command(capsys):
    """``cosim run --sed 7``: run's usage and the option it resembles, not the top-level usage."""
    for argv, usage, near in ((["run", "--sed", "7"], "usage: cosim run", "--seed"),
                              (["plot", "x.npz", "--out", "x.png", "--legnd", "right"], "usage: cosim plot", "--legend")):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.startswith(usage), err
        assert f"unrecognized arguments: {argv[-2] if near == '--legend' else '--sed'}" in err
        assert f"(did you mean {near}?)" in err and "usage: cosim [-h]" not in err


def test_a_bad_observer_is_exit_2_naming_it(tmp_path, monkeypatch, capsys):
    """``--observer`` of cosim run and cosim sweep: a module found nowhere, a class that is not an Observer, a
    value that is not ``module:attr``: exit 2 and one line naming --observer, before any trial or store."""
    monkeypatch.chdir(tmp_path)
    for spec, needle in (("nomodule:X", "cannot import module 'nomodule'"),
                         ("cosim:Planner", "not a cosim.Observer subclass"), ("justaword", "must be 'module:attr'")):
        for argv in (["run", "--quiet", "--observer", spec],
                     ["sweep", str(ROOT / "sweeps" / "smoke.toml"), "--db", "s.db", "--quiet", "--observer", spec]):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err
            assert err.startswith("cosim: error: --observer: ") and needle in err and err.count("\n") == 1, err
    assert not (tmp_path / "s.db").exists()
