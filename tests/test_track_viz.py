"""The Rerun recording of a track-mode trial (issue 35 item 6): the custody series, each UAV's belief estimate and
its error, the acquisition and the losses as events, read back from the real .rrd with the ``rerun`` CLI and
checked against the trial's own trace and summary; recording changes nothing."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.engine import Observer


class Held(Observer):
    """Per camera frame: its time and whether some footprint holds the car (and sees it)."""

    def __init__(self):
        self.rows: list[tuple[float, bool]] = []

    def on_camera(self, sim, frame) -> None:
        self.rows.append((float(frame.t), bool(sim.state.in_footprint.any())))


def _rerun() -> str:
    exe = Path(sys.executable).parent / "rerun"
    found = str(exe) if exe.exists() else shutil.which("rerun")
    if not found:
        pytest.fail("the rerun CLI (from rerun-sdk) is not installed beside the interpreter nor on PATH")
    return found


def _chunks(text: str, entity: str, column: str) -> list[str]:
    """The printed chunks of ``entity`` that carry ``column``."""
    return [c for c in text.split("\nChunk(")[1:] if f" - {entity} - " in c.split("\n", 1)[0] and column in c]


def _seconds(iso: str) -> float:
    m = re.fullmatch(r"PT(?:(\d+)M)?([\d.]+)S", iso)
    return 60.0 * int(m.group(1) or 0) + float(m.group(2))


def test_a_track_recording_shows_custody_estimates_and_losses(tmp_path):
    """The forced occlusion of tests/test_track.py (a tall block over the east of the lab grid, one UAV that sees
    the whole grid): the recording's ``scalars/custody`` is the trace's custody at every frame after the
    acquisition, ``scalars/estimate_error`` and ``world/uav/0/estimate`` have a row per such frame, and the events
    name the acquisition, each loss from the time its gap began, the regain after it and the loss still open at the
    end, with the summary's lengths."""
    from cosim.world.buildings import write_box_buildings

    block = write_box_buildings(tmp_path / "block.buildings.npz", [(45.0, -100.0, 300.0, 300.0, 1000.0)])
    sc = cosim.load_scenario(None, [
        "sim.mission=track", "sim.max_time_s=30", "agents.count=1", "agents.start=[[30.0, 60.0]]",
        "agents.altitude_m=300", "agents.speed_mps=0.01", "filter.particles=200", "track.loss_s=1",
        "camera.beta=0.05", "camera.occlusion=true", f'network.buildings="{block}"'])
    rrd, held = tmp_path / "track.rrd", Held()
    s = cosim.run_trial(sc, 20, rrd=str(rrd), observers=[held])
    plain = cosim.run_trial(sc, 20)
    assert {k: v for k, v in s.items() if k != "timing"} == {k: v for k, v in plain.items() if k != "timing"}
    tr = s["track"]
    assert len(tr["reacquire_s"]) >= 1 and len(tr["loss_lengths_s"]) == len(tr["reacquire_s"]) + 1  # (the trial)

    out = subprocess.run([_rerun(), "rrd", "print", "-vvv", str(rrd)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    series = {}
    for c in _chunks(text, "/scalars/custody", "Scalars:scalars"):
        for t, v in re.findall(r"┆ (PT[\dMS.]+)\s+┆ \[([\d.]+)\]", c):
            series[_seconds(t)] = float(v)
    want = {t: 1.0 if h else 0.0 for t, h in held.rows if t > tr["acquired_s"]}
    assert len(series) == tr["frames"] == len(want) and series == want
    assert sum(1 for v in series.values() if v == 0.0) * 0.25 == pytest.approx(tr["lost_s"])  # (every gap a loss)
    for entity, column in (("/scalars/estimate_error", "Scalars:scalars"), ("/world/uav/0/estimate", "positions")):
        rows = sum(int(re.match(r"\S+ with (\d+) rows", c).group(1)) for c in _chunks(text, entity, column))
        assert rows == tr["frames"], entity

    events = re.findall(r"┆ \[(?:INFO|WARN|ERROR)\]\s+┆ \[([^\]]+)\]", text)
    assert f"acquisition by UAV 0 at {tr['acquired_s']:.2f} s: custody measured from the next frame" in events
    losses = [e for e in events if e.startswith("loss: ")]
    regained = [float(m) for e in events for m in re.findall(r"^custody regained at .* after a loss of ([\d.]+) s$", e)]
    assert len(losses) == tr["losses"] and regained == pytest.approx(tr["reacquire_s"])
    starts = [float(re.search(r"from ([\d.]+) s", e).group(1)) for e in losses]
    assert starts[0] - tr["acquired_s"] == pytest.approx(tr["first_loss_s"])
    assert any(e == f"the trial ended in a loss of {tr['loss_lengths_s'][-1]:.2f} s (from {starts[-1]:.2f} s)"
               for e in events)


def test_the_layout_of_a_track_recording_has_the_custody_and_error_series():
    from cosim.viz.layout import blueprint
    from cosim.world.cache import resolve_network

    net = cosim.load_network(resolve_network("lab_grid"))

    def series(track: bool) -> list[str]:
        found = []

        def walk(c):
            if type(c).__name__ == "TimeSeriesView":
                found.append(c.origin if isinstance(c.origin, str) else str(c.origin))
            for x in getattr(c, "contents", None) or []:
                walk(x)

        walk(blueprint(net, 2, track=track).root_container)
        return found

    assert len(series(True)) == len(series(False)) + 2
    assert any("custody" in o for o in series(True)) and not any("custody" in o for o in series(False))
    assert any("estimate_error" in o for o in series(True))
