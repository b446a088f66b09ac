"""A trial's summary: the dict ``Simulation.run`` returns and ``cosim run --summary`` writes (see the
README's "Summary JSON"), and its one-paragraph form for the terminal."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from cosim import __version__


def versions() -> dict[str, str]:
    """The versions of cosim, SUMO, numpy and rerun-sdk in this process (a fresh dict each call)."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> dict[str, str]:  # importlib.metadata reads the installed packages' files: 0.5 ms a call
    from importlib.metadata import PackageNotFoundError, version

    from cosim.world.traffic import sumo_version

    out = {"cosim": __version__, "sumo": sumo_version(), "numpy": np.__version__}
    try:
        out["rerun-sdk"] = version("rerun-sdk")
    except PackageNotFoundError:  # pragma: no cover
        out["rerun-sdk"] = "not installed"
    return out


def _head(sc, seed: int, agent_seed: int) -> dict[str, Any]:
    return {"scenario": sc.source or sc.name, "name": sc.name, "seed": int(seed), "agent_seed": int(agent_seed)}


def outcome(sc, seed: int, agent_seed: int, *, status: str, acquisition: float | None, localized: float | None,
            captured_by: int | None, t: float, steps: int, reinsertions: int, map_size_m: float, comm_radius_m: float,
            agents: list[dict[str, Any]], timing: dict[str, Any]) -> dict[str, Any]:
    """The summary of a trial that ran (captured, censored, interrupted, timeout, or still running)."""
    return {**_head(sc, seed, agent_seed), "status": status, "captured": status == "captured",
            "acquisition_time_s": acquisition, "localized_time_s": localized, "captured_by": captured_by,
            "sim_time_s": t, "steps": int(steps), "error": None, "target_reinsertions": int(reinsertions),
            "map_size_m": map_size_m, "comm_radius_m": comm_radius_m, "agents": agents, "timing": timing}


def failed_summary(sc, seed: int, agent_seed: int, error: str, wall_time_s: float) -> dict[str, Any]:
    """The summary of a trial that failed (a SUMO error, a bug, a planner's or fusion rule's exception)."""
    return {**_head(sc, seed, agent_seed), "status": "failed", "captured": False, "acquisition_time_s": None,
            "localized_time_s": None, "captured_by": None, "sim_time_s": 0.0, "steps": 0, "error": error,
            "timing": {"wall_time_s": wall_time_s, "startup_s": None, "real_time_factor": None}, "agents": []}


def format_result(s: dict[str, Any], *, compiled_kernels: int | None = None) -> str:
    """One paragraph for the terminal: the outcome, the seeds, the times and the speed, each named: the wall time
    split into the start-up (SUMO, the network, the filters' priors; with ``compiled_kernels`` > 0 it says that
    the kernels were compiled in it, a first run's cost) and the loop, whose speed is the real-time factor (simulated
    seconds per wall second of the loop, ``timing.real_time_factor``)."""
    tm = s.get("timing") or {}
    rtf = tm.get("real_time_factor")
    if s["status"] == "captured":
        head = f"Captured: UAV {s['captured_by']} acquired the target at {s['acquisition_time_s']:.2f} s"
    elif s["status"] == "censored":
        head = f"Not captured within {s['sim_time_s']:.0f} s (censored)"
    elif s["status"] == "failed":
        head = f"Trial failed: {s.get('error')}"
    else:
        head = f"Trial {s['status']} at {s['sim_time_s']:.2f} s"
    tr = s.get("track")  # a track-mode trial that acquired the car: its custody after the acquisition
    if tr and tr.get("custody") is not None:
        n = tr["losses"]
        head += (f"; custody {tr['custody']:.0%} of the {tr['frames']} camera frames after it, {n} loss"
                 f"{'es' if n != 1 else ''} ({tr['lost_s']:.1f} s lost, gaps > {tr['loss_s']:g} s)")
    loc = s.get("localized_time_s")  # said only when it happened (rare before capture: no news otherwise)
    loc_txt = f"first localized (>= 0.5 of a filter's mass on the target's edge) at {loc:.2f} s; " if loc is not None \
        else ""
    wall = tm.get("wall_time_s") or 0.0
    startup = tm.get("startup_s")
    net = (s.get("config") or {}).get("network") or {}
    net_name = net.get("name") or Path(net.get("file") or "?").name
    parts = []
    if startup is not None:
        n = compiled_kernels or 0
        why = f", including compiling {n} kernel{'s' if n != 1 else ''} (cached for later runs)" if n else ""
        parts.append(f"start-up {startup:.2f} s{why}")
    loop_wall = tm.get("loop_wall_time_s")
    if rtf:
        loop_txt = f"the loop {loop_wall:.2f} s" if loop_wall is not None else "the loop"
        parts.append(f"{loop_txt} at {rtf:,.0f}x real time (simulated seconds per wall second of the loop)")
    return (f"{head} ({s['scenario']} on {net_name}, seed {s['seed']}, agent seed {s['agent_seed']}). {loc_txt}"
            f"{s['steps']} steps of simulated time {s['sim_time_s']:.2f} s in {wall:.2f} s wall"
            + (f": {'; '.join(parts)}." if parts else "."))
