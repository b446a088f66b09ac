"""The engine's outcomes, pinned: a fixed set of short trials must give the recorded outcome fields.

The fixture ``tests/fixtures/engine_outcomes.json`` was recorded before the engine was refactored into
``cosim.Simulation`` (issue: public engine), and pins what every later change must keep bit for bit:
status, times, steps, who captured, reinsertions, map size, comm radius and the per-UAV counters.
A change that must alter results re-records it in the same commit, with the reason in the message:

    python tests/test_engine_fixture.py --record
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "engine_outcomes.json"
AGS = str(REPO / "scenarios" / "aguascalientes_paper.toml")
CENTRO = "network.name=aguascalientes_centro"

#: name -> (scenario file or None for the built-in lab grid, overrides, seed, agent seed, record?)
CASES: dict[str, tuple[str | None, list[str], int, int | None, bool]] = {
    "lab_mi": (None, ["sim.max_time_s=120"], 7, None, False),
    "lab_mi_rrd": (None, ["sim.max_time_s=120"], 7, None, True),
    "lab_random": (None, ["sim.max_time_s=120", "planner.kind=random"], 4, None, False),
    "lab_random_goal": (None, ["sim.max_time_s=120", "planner.kind=random_goal"], 2, None, False),
    "lab_joint_A3": (None, ["sim.max_time_s=120", "comms.fusion=joint", "comms.radius_frac=1.0",
                            "agents.count=3"], 3, None, False),
    "lab_loss_path_P2": (None, ["sim.max_time_s=120", "comms.loss_prob=0.3", "comms.radius_frac=1.0",
                                "planner.edge_target=path", "planner.horizon_edges=2"], 2, 50, False),
    "grid6_A4": (None, ["sim.max_time_s=120", "network.name=grid6", "agents.count=4"], 4, None, False),
    "grid6_A4_bg_rrd": (None, ["sim.max_time_s=60", "network.name=grid6", "agents.count=4",
                               "traffic.background_vehicles=4", "comms.fusion=joint"], 7, None, True),
    # the paper's scenario on the stand-in it was pinned on (the scenario moved to the downtown city since)
    "ags_A4D100P3": (AGS, ["sim.max_time_s=120", CENTRO], 1, None, False),
    "ags_A4D100P3_joint_rrd": (AGS, ["sim.max_time_s=120", "comms.fusion=joint", CENTRO], 2, None, True),
    "ags_A4_random": (AGS, ["sim.max_time_s=120", "planner.kind=random", CENTRO], 4, None, False),
    # recorded when the downtown city (search area + margin) was added
    "downtown_A4D100P3": (AGS, ["sim.max_time_s=120"], 1, None, False),
}

OUTCOME_FIELDS = ("status", "captured", "acquisition_time_s", "localized_time_s", "sim_time_s", "steps",
                  "captured_by", "target_reinsertions", "map_size_m", "comm_radius_m")
AGENT_FIELDS = ("id", "distance_m", "messages_sent", "bytes_sent", "fusions", "detections", "false_positives",
                "resamples", "filter_collapses")


def outcome(summary: dict) -> dict:
    out = {k: summary[k] for k in OUTCOME_FIELDS}
    out["agents"] = [{k: a[k] for k in AGENT_FIELDS} for a in summary["agents"]]
    return out


def run_case(name: str, tmp: Path) -> dict:
    from cosim.config.scenario import load_scenario
    from cosim import run_trial

    path, overrides, seed, agent_seed, record = CASES[name]
    sc = load_scenario(path, overrides)
    rrd = str(tmp / f"{name}.rrd") if record else None
    summary = run_trial(sc, seed, agent_seed, rrd=rrd)
    assert summary["status"] in ("captured", "censored"), summary.get("error")
    return outcome(summary)


def _needs_ags(name: str) -> bool:
    return CASES[name][0] == AGS


@pytest.fixture(scope="module")
def expected() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.mark.parametrize("name", sorted(CASES))
def test_outcome_matches_fixture(name, expected, tmp_path, request):
    if _needs_ags(name):
        request.getfixturevalue("aguascalientes_downtown" if CENTRO not in CASES[name][1] else "aguascalientes_centro")
    assert run_case(name, tmp_path) == expected[name]


def test_fixture_covers_every_case(expected):
    assert sorted(expected) == sorted(CASES)
    # recording on or off: the same outcome
    assert expected["lab_mi"] == expected["lab_mi_rrd"]
    # the set exercises captures and censoring, every planner kind and both fusion rules
    assert {expected[n]["status"] for n in CASES} == {"captured", "censored"}


if __name__ == "__main__":  # python tests/test_engine_fixture.py --record
    import tempfile

    if sys.argv[1:] != ["--record"]:
        sys.exit(__doc__)
    sys.path.insert(0, str(REPO))
    from cosim.osm import import_recipe

    import_recipe(REPO / "networks" / "aguascalientes_centro.toml")
    import_recipe(REPO / "networks" / "aguascalientes_downtown.toml")
    with tempfile.TemporaryDirectory() as tmp:
        data = {name: run_case(name, Path(tmp)) for name in sorted(CASES)}
    FIXTURE.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    for name, o in data.items():
        print(f"{name:26s} {o['status']:9s} t={o['sim_time_s']:.2f} s")
