"""The benchmarks' library (cosim/study/bench) and its command line (tools/bench.py), without running a benchmark:
the configuration names, the comparison's overrides, the report's row format (docs/benchmarks.md and the README
quote its rows), the command line's keys, and the sizes that keep tools/bench.py a thin wrapper."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from cosim.study.bench import KEYS, Bench, report
from cosim.study.bench.compare import compare_overrides
from cosim.study.bench.context import config_overrides, fmt, parse_config

ROOT = Path(__file__).resolve().parents[1]


def load_tool():
    spec = importlib.util.spec_from_file_location("bench_tool", ROOT / "tools" / "bench.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_configuration_names_and_overrides():
    assert parse_config("A4D100P3") == (4, 1.0, 3)
    assert parse_config("A20D20P3") == (20, 0.2, 3)
    assert config_overrides("A6D100P5", "grid9", 30.0) == [
        "agents.count=6", "comms.radius_frac=1.0", "planner.horizon_edges=5", "sim.max_time_s=30.0",
        'network.name="grid9"']
    over = compare_overrides("A2D100P3", 120.0)  # the child's warm-up replaces the last item
    assert over[-1] == "sim.max_time_s=120.0" and sum(o.startswith("sim.max_time_s") for o in over) == 1


def test_a_bench_has_the_shape_of_its_run():
    quick, full = Bench(ROOT, quick=True), Bench(ROOT)
    assert (quick.trial_s, quick.seeds) == (30.0, [0, 1]) and (full.trial_s, full.seeds) == (120.0, [0, 1, 2, 3, 4])
    assert full.paper_toml.exists() and full.canyon_toml.exists()
    assert full.scenario_args("A4D100P3", "grid9", 5.0)[0] == str(full.paper_toml)


def test_the_report_prints_the_rows_the_docs_quote(capsys):
    out = {"fusion_us": {"lab_grid": 62.0},
           "rtf_team": {"aguascalientes_downtown": {
               "independent": {"rtf": 626.0, "vs_independent": 1.0},
               "bins_25": {"rtf": 455.0, "vs_independent": 0.73}}}}
    report(out, {"filter_info": {}, "top": {}, "trials": {}, "per_tick": {}}, ["a note"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("machine: python ")
    rows = [" ".join(line.split()) for line in lines[2:]]
    assert rows == ["fusion_us lab_grid 62.00 us",
                    "rtf_team_independent aguascalientes_downtown A4D100P3 626x 1.00 x independent",
                    "rtf_bins_25 aguascalientes_downtown A4D100P3 455x 0.73 x independent (target >= 0.67: met)",
                    "note: a note"]
    assert (fmt(1114.2, "x"), fmt(7.84, " us"), fmt(None)) == ("1,114x", "7.84 us", "n/a")


def test_the_command_line_knows_the_keys_and_refuses_others(capsys):
    tool = load_tool()
    with pytest.raises(SystemExit) as exc:
        tool.main(["--only", "rtf,no_such_key"])
    assert exc.value.code == 2 and "unknown key(s) no_such_key" in capsys.readouterr().err
    assert all(k in tool.__doc__ for k in KEYS)  # the docstring documents every key


def test_the_tool_is_a_thin_wrapper_and_the_library_files_are_small():
    assert len((ROOT / "tools" / "bench.py").read_text(encoding="utf-8").splitlines()) <= 200
    big = {p.name: n for p in (ROOT / "cosim" / "study" / "bench").glob("*.py")
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > 500}
    assert not big, big
