"""A target that drives like a car, and filters that know where cars go (docs/results.md; issue 26, in part):
the trials of a sweep file (sweeps/motion_trips.toml) re-run with a tracing observer. Per configuration: the
acquisition time (censored at sim.max_time_s), the mass the filters put on the target's true edge (× the uniform
value, mean over frames and UAVs), the share of trials localised before capture and the filters' calibration (the
summary's exact measure, ``belief.calibration``: predicted mass under the footprints against sightings, each UAV up
to its first positive; docs/method.md, "Calibration"); then the paired comparisons fixed in the sweep file.

    python tools/motion_study.py sweeps/motion_trips.toml [--set network.name=monaco] [--trials 120] [--workers 2]
    python tools/motion_study.py sweeps/motion_trips.toml --oracle-destination --configs TripsDM_mi TripsDM_eig

``--oracle-destination`` is a probe, not a filter: after every tick it sets every particle's destination to
the target's true current destination (filter.motion = destinations, trips target), so the belief knows where
the car is going and only its position and speed are uncertain. It bounds what direction can add to the mass on
the true edge.

The observer changes nothing in the trials it watches: the times equal those of `cosim sweep` on the same file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np
from scipy.stats import wilcoxon
from tqdm import tqdm

import cosim
from cosim.belief.calibration import interval
from cosim.report import hl_interval, hodges_lehmann
from cosim.report.tables import markdown
from cosim.study.sweep import agent_seed, load_sweep, world_seed

#: (A, B, what it asks): A faster than B, one-sided signed-rank
PAIRS = (("TripsTM_mi", "TripsRT_mi", "turn model vs uniform turns, trips target, mi"),
         ("TripsTM_eig", "TripsRT_eig", "turn model vs uniform turns, trips target, eig"),
         ("TripsDM_mi", "TripsRT_mi", "destinations vs uniform turns, trips target, mi"),
         ("TripsDM_eig", "TripsRT_eig", "destinations vs uniform turns, trips target, eig"),
         ("TripsDM_mi", "TripsTM_mi", "destinations vs turn model, trips target, mi"),
         ("TripsDM_eig", "TripsTM_eig", "destinations vs turn model, trips target, eig"),
         ("TurnsTM_mi", "TurnsRT_mi", "turn model vs uniform turns, random-turns target (the wrong model), mi"),
         ("TurnsDM_mi", "TurnsRT_mi", "destinations vs uniform turns, random-turns target (the wrong model), mi"),
         ("TripsRT_mi", "TurnsRT_mi", "trips vs random-turns target, uniform-turn filters, mi"),
         ("TripsDS_mi", "TripsRT_mi", "destinations + street speeds vs uniform turns + paper speeds, trips target, mi"),
         ("TripsDS_eig", "TripsRT_eig", "destinations + street speeds vs uniform turns + paper speeds, trips target, eig"),
         ("TripsDS_mi", "TripsDM_mi", "street vs paper speeds, destinations filter, trips target, mi"))

class Belief(cosim.Observer):
    """Per camera frame: the filters' mass on the target's edge (× uniform)."""

    def __init__(self):
        self.mass = []

    def on_camera(self, sim, fr):
        st = sim.state
        if st.pmf is not None:
            self.mass.append(float(st.pmf[:, st.target_edge].mean()) * int(sim.net.in_area.sum()))


class OracleDestination(cosim.Observer):
    """The probe of ``--oracle-destination``: every particle's destination is the target's own, and with
    ``speed`` (``--oracle-speed``) its speed the target's too (it changes the trial it watches, on purpose)."""

    def __init__(self, speed: bool = False):
        self.speed = speed

    def on_tick(self, sim):
        bank = sim.parts.backend.bank
        d = sim.state.target_destination
        if bank is None or bank.next_hop is None or d < 0:
            return
        j = int(bank.next_hop.dest_index[d])
        if j >= 0:
            sim.parts.backend.sync()  # (the worker's jobs done: the arrays are the loop's to write)
            bank.dest[...] = j
            if self.speed:
                bank.v[...] = min(sim.state.target.speed, bank.vmax)


def _chunk(job):
    """Trials ``k0 .. k1 - 1`` of one configuration: their times, masses and localisations in trial order, and the
    calibration sums of the summaries (predicted, seen, variance)."""
    path, overrides, cfg, k0, k1, oracle, oracle_speed = job
    sw = load_sweep(path, overrides)
    sc = sw.scenario(cfg)
    T = sc.sim.max_time_s
    times, mass, loc, cal = [], [], [], np.zeros(3)
    with cosim.Runner() as r:
        for k in range(k0, k1):
            ob = Belief()
            obs = [OracleDestination(oracle_speed), ob] if oracle else [ob]
            s = r.run(sc, world_seed(sw.seed, k), agent_seed(sw.seed, k, cfg), observers=obs)
            if s["status"] == "failed":
                raise RuntimeError(f"{cfg} trial {k} failed: {s.get('error')}")
            times.append(s["acquisition_time_s"] if s["captured"] else T)
            mass.append(np.mean(ob.mass) if ob.mass else np.nan)
            loc.append(s["localized_time_s"] is not None and (not s["captured"] or s["localized_time_s"] <= s["acquisition_time_s"]))
            c = (s.get("belief") or {}).get("calibration") or {}
            cal += (c.get("predicted", 0.0), c.get("seen", 0), c.get("variance", 0.0))
    return cfg, k0, times, mass, loc, cal


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--trials", type=int)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=20, help="trials per job (the workers take jobs in turn)")
    ap.add_argument("--configs", nargs="*", help="only these configurations of the sweep file")
    ap.add_argument("--oracle-destination", action="store_true",
                    help="probe: the particles' destinations set to the target's own (module docstring)")
    ap.add_argument("--oracle-speed", action="store_true", help="with --oracle-destination: their speeds too")
    a = ap.parse_args(argv)
    sw = load_sweep(a.sweep, a.set)
    n = a.trials or sw.trials
    if n < 1 or a.chunk < 1 or a.workers < 1:
        ap.error("--trials, --chunk and --workers must be at least 1")
    t0 = time.perf_counter()
    cfgs = [c.name for c in sw.configs if not a.configs or c.name in a.configs]
    if a.configs and set(a.configs) - set(cfgs):
        ap.error(f"no such configuration in {a.sweep}: {', '.join(sorted(set(a.configs) - set(cfgs)))}")
    jobs = [(a.sweep, a.set, c, k0, min(n, k0 + a.chunk), a.oracle_destination, a.oracle_speed)
            for c in cfgs for k0 in range(0, n, a.chunk)]
    if a.workers > 1:  # the workers fill the cores: one thread each, as in cosim sweep
        os.environ["COSIM_THREADS"] = "1"
    parts = {}
    with ProcessPoolExecutor(a.workers) as ex:
        futures = [ex.submit(_chunk, j) for j in jobs]
        with tqdm(total=len(cfgs) * n, unit="trial", file=sys.stderr, disable=None) as bar:
            for f in as_completed(futures):
                cfg, k0, *rest = f.result()
                parts[cfg, k0] = rest
                bar.update(len(rest[0]))
    res = {}
    for cfg in cfgs:  # each configuration's trials in trial order, whichever worker ran them
        got = [parts[cfg, k0] for k0 in range(0, n, a.chunk)]
        t, m, l = (np.concatenate([g[i] for g in got]) for i in range(3))
        c = sum(g[3] for g in got)
        res[cfg] = (t, m, l.astype(bool), interval(*c))
    rows = [[cfg, n, f"{np.median(t):.1f}", f"{np.nanmean(m):.2f}×", f"{100 * l.mean():.0f} %", f"{cal['predicted']:.1f}",
             f"{cal['seen']:.0f}", "-" if cal["ratio"] is None else
             f"{cal['ratio']:.2f} [{cal['ratio_lo']:.2f}, {cal['ratio_hi']:.2f}]"]
            for cfg, (t, m, l, cal) in res.items()]
    print(markdown(["configuration", "trials", "median s", "mass on the true edge (× uniform)", "localised before capture",
                    "predicted P", "seen S", "P / S [95 %]"], rows, right=range(1, 8)))
    print()
    out = []
    for A, B, what in PAIRS:
        if A not in res or B not in res:
            continue
        d = res[A][0] - res[B][0]
        lo, hi = hl_interval(d, B=2000)
        p = wilcoxon(res[A][0], res[B][0], alternative="less").pvalue if np.any(d != 0) else 1.0
        dm = res[A][1] - res[B][1]
        pm = wilcoxon(dm).pvalue if np.any(dm != 0) else 1.0
        out.append([what, f"{A} − {B}", f"{hodges_lehmann(d):+.1f} s [{lo:+.1f}, {hi:+.1f}]",
                    f"{100 * hodges_lehmann(d) / np.median(res[B][0]):+.0f} %", f"{p:.3g}",
                    f"{np.nanmean(res[A][1]):.2f} vs {np.nanmean(res[B][1]):.2f}× (p {pm:.2g})"])
    print(markdown(["question", "A − B", "HL shift [95 %]", "% of B's median", "p (A faster)", "true-edge mass (two-sided p)"],
                   out, right=range(2, 6)))
    print(f"\n{len(cfgs)} configurations × {n} trials in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
