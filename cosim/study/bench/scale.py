"""Swarm scale and threads: whole trials of up to 100 UAVs with their stage times (``scale``), and one thread
against two in the bench's process (``threads``)."""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from .context import FUSION_NET, GROUPS, SCALE_NET, SCALE_ROWS, SCALE_ROWS_DOWNTOWN, TRIAL_NET, Bench, log
from .trials import run_trials, stage_times


def bench_scale(b: Bench, extra: dict) -> dict:
    """The ``scale`` rows on grid30 and at the downtown city's E: one seed's trial (untimed, so the default
    thread choice applies), then a timed run for the stage times (into ``extra["per_tick"]``)."""
    out: dict = {}
    Ts = b.pick(10.0, 30.0)
    for net_name, rows_spec in ((SCALE_NET, SCALE_ROWS), (FUSION_NET, SCALE_ROWS_DOWNTOWN)):
        net = b.net(net_name)
        if net is None:
            out[net_name] = None
            continue
        out[net_name] = {}
        b.runner.run(b.scenario(net_name, "A2D100P3", 2.0), seed=99)
        base = None
        for label, cfg, extra_over in rows_spec:
            log(f"scale {label} on {net_name} (max {Ts:g} s) ...")
            sc = b.scenario(net_name, cfg, Ts, extra_over)
            r = run_trials(b, sc, [0])
            share, per_tick, _ = stage_times(b, sc, [0])
            extra["per_tick"][f"{net_name} {label}"] = per_tick
            ms = {g: share[g] * 1000.0 / r["rtf"] for g in GROUPS}  # wall ms per simulated second
            row = {"rtf": r["rtf"], "edges": net.n_edges, "uavs": sc.agents.count,
                   "particles": sc.filter.particles, "wall_ms_per_sim_s": ms, "time_share": share}
            if base is None:
                base = ms
            else:
                row["growth_vs_first"] = {g: (ms[g] / base[g]) if base[g] > 0 else None for g in GROUPS}
            out[net_name][label] = row
    return out


def bench_threads(b: Bench, T: float, seeds, rounds: int) -> dict:
    """rtf on one thread and on two (``COSIM_THREADS``) for A4D100P3 and A6D100P5: in each round every seed's
    trial runs on one thread and on two, back to back (which goes first alternates by round), so a slow spell
    of this shared machine hits both alike; a round's ratio is its loop time on one thread over that on two."""
    from cosim.study.trial import run_trial

    old = os.environ.get("COSIM_THREADS")
    out = {}
    try:
        for cfg in ("A4D100P3", "A6D100P5"):
            sc = b.scenario(TRIAL_NET, cfg, T)
            for n in ("1", "2"):  # warm both kernel sets
                os.environ["COSIM_THREADS"] = n
                b.runner.run(b.scenario(TRIAL_NET, cfg, 5.0), seed=99)
            frame_kernel = frame_kernel_timer(b, cfg)
            r1, r2, rr, same, kr = [], [], [], True, []
            for k in range(rounds):
                log(f"threads {cfg} on {TRIAL_NET}, round {k + 1}/{rounds} ...")
                kt = {n: frame_kernel(n) for n in ((1, 2) if k % 2 == 0 else (2, 1))}
                kr.append(kt[1] / kt[2])
                wall = {"1": 0.0, "2": 0.0, "rows": 0.0}
                sim = 0.0
                for s in seeds:
                    got = {}
                    for n in (("1", "2", "rows") if k % 2 == 0 else ("rows", "2", "1")):
                        os.environ["COSIM_THREADS"] = "1" if n == "1" else "2"
                        os.environ["COSIM_WORKER"] = "0" if n == "rows" else "1"
                        summ = run_trial(sc, s, 1000 + s, runner=b.runner)
                        if summ["status"] == "failed":
                            raise RuntimeError(f"trial failed: {summ.get('error')}")
                        wall[n] += summ["timing"]["loop_wall_time_s"]
                        got[n] = {key: v for key, v in summ.items() if key != "timing"}
                    same &= got["1"] == got["2"] == got["rows"]
                    sim += got["1"]["sim_time_s"]
                r1.append(sim / wall["1"])
                r2.append(sim / wall["2"])
                rr.append(sim / wall["rows"])
            ratios = [b2 / a for a, b2 in zip(r1, r2)]
            rows = [b2 / a for a, b2 in zip(r1, rr)]
            out[cfg] = {"rtf_1": statistics.median(r1), "rtf_2": statistics.median(r2),
                        "ratio": statistics.median(ratios), "ratios": ratios, "same": same,
                        "rtf_rows": statistics.median(rr), "rows_ratio": statistics.median(rows), "rows_ratios": rows,
                        "kernel_ratio": statistics.median(kr), "kernel_ratios": kr}
    finally:
        os.environ.pop("COSIM_WORKER", None)
        if old is None:
            os.environ.pop("COSIM_THREADS", None)
        else:
            os.environ["COSIM_THREADS"] = old
    return out


def frame_kernel_timer(b: Bench, cfg: str):
    """A function n -> us per call of the camera-frame kernel alone on n threads, on the filters of a
    ``cfg`` trial at its last frame (10 s in, or its capture): what this machine gives two threads at that
    moment, without SUMO, Python or the other stages."""
    import numba

    from cosim.engine import Observer

    class Grab(Observer):  # the filters and the UAVs' poses at the trial's last camera frame
        def on_camera(self, sim, frame):
            bank = sim.parts.backend.bank
            self.bank, self.xy, self.yaw = bank, np.ascontiguousarray(frame.xy), frame.yaw.copy()
            self.saved = [np.copy(a) for a in (bank.edge, bank.s, bank.v, bank.w)]

    grab = Grab()
    b.runner.run(b.scenario(TRIAL_NET, cfg, 10.0), seed=3, agent_seed=1003, observers=[grab])
    bank, saved, U = grab.bank, grab.saved, grab.bank.U
    lk = (np.full(U, 0.05), np.full(U, 0.99))  # z = 0 everywhere

    def timer(n: int) -> float:
        old = numba.get_num_threads()
        numba.set_num_threads(n)
        try:
            frame = lambda: bank.frame(0.25, lk, grab.xy, grab.yaw, 18.6, 25.0, parallel=n > 1)  # noqa: E731
            frame()
            t0 = time.perf_counter()
            for _ in range(100):
                frame()
            return 1e6 * (time.perf_counter() - t0) / 100
        finally:
            numba.set_num_threads(old)
            for a, b_ in zip((bank.edge, bank.s, bank.v, bank.w), saved):  # the same particles every time
                a[:] = b_

    return timer
