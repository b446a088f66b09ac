"""How the planners fly: the measurements behind docs/method.md's "footprint sensitivity of P1 and P3".

    python tools/planner_probe.py [--sweep sweeps/planner_footprint.toml] [--trials 40] [--configs A B ...]

For each configuration of the sweep file, the first ``--trials`` paired trials (the sweep's own seeds) are
re-run with a tracing observer (nothing changes the trials it watches). Per configuration it prints:

- ``uturn``: share of plans whose first edge leads straight back to where the UAV came from;
- ``revisit``: share of plans whose first edge this UAV flew in the last 60 s (either direction);
- ``cover``: distinct undirected roads flown per UAV per 100 s;
- ``c_frame``: the mean mass of the UAV's own belief inside its footprint per frame (C(S), eq. 34; compare it
  with ``exposed`` only as a description: summed over whole trials the two are not a calibration test, false
  positives do not end a trial);
- ``calib``: the exact calibration of the beliefs, P / S of the summaries' ``belief.calibration`` (predicted mass
  under the footprints against sightings, each UAV up to its first positive; docs/method.md, "Calibration");
- ``exposed``: share of frames with the target in some footprint, ``missed``: target in a footprint and
  no detection (the β misses), both up to the acquisition;
- ``first_look``: median time to the first frame with the target in a footprint, and the median
  acquisition time.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import cosim
from cosim.report.tables import TextTable
from cosim.study.sweep import agent_seed, load_sweep, world_seed

ROOT = Path(__file__).resolve().parents[1]
TABLE = TextTable((("config", 10, ""), ("uturn", 6, ".3f"), ("revisit", 7, ".3f"), ("cover", 6, ".2f"),
                   ("c_frame", 8, ".4f"), ("exposed", 7, ".4f"), ("missed", 6, ".3f"), ("first_look", 10, ".1f"),
                   ("acq", 6, ".1f"), ("calib", 6, ".2f")))


class Flight(cosim.Observer):
    def on_start(self, sim):
        self.net = net = sim.net
        # undirected road id: the pair of junctions
        a, b = np.minimum(net.from_node, net.to_node), np.maximum(net.from_node, net.to_node)
        self.road = a.astype(np.int64) * (net.n_nodes + 1) + b
        self.prev: dict[int, int] = {}
        self.flown: dict[int, dict[int, float]] = {}
        self.plans = self.uturns = self.revisits = 0
        self.c, self.frames, self.exposed, self.missed = [], 0, 0, 0
        self.first_look = None

    def on_plan(self, sim, i):
        st = sim.state
        path = st.paths[i]
        if len(path) == 0:
            return
        e = int(path[0])
        t = st.t
        prev = self.prev.get(i)
        if prev is not None:
            self.plans += 1
            self.uturns += int(self.net.to_node[e] == self.net.from_node[prev])
            last = self.flown.setdefault(i, {}).get(int(self.road[e]))
            self.revisits += int(last is not None and t - last <= 60.0)
        self.prev[i] = e
        self.flown.setdefault(i, {})[int(self.road[e])] = t

    def on_camera(self, sim, fr):
        st = sim.state
        self.frames += 1
        inside = np.asarray(st.in_footprint)
        if inside.any():
            self.exposed += 1
            self.missed += int(not np.asarray(fr.z)[inside].any())
            if self.first_look is None:
                self.first_look = fr.t
        p = st.particles
        if p is None:
            return
        pts = sim.net.positions(np.asarray(p.edge), np.asarray(p.s))
        U = pts.shape[0]
        cos, sin = np.cos(fr.yaw), np.sin(fr.yaw)
        dx, dy = pts[..., 0] - np.asarray(fr.xy)[:, None, 0], pts[..., 1] - np.asarray(fr.xy)[:, None, 1]
        u, v = dx * cos[:, None] + dy * sin[:, None], -dx * sin[:, None] + dy * cos[:, None]
        ins = (np.abs(u) <= np.asarray(fr.half_along).reshape(-1, 1)) & (np.abs(v) <= np.asarray(fr.half_across).reshape(-1, 1))
        self.c.append(float((np.asarray(p.w) * ins).sum(axis=1).mean()) if U else 0.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default=str(ROOT / "sweeps" / "planner_footprint.toml"))
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--configs", nargs="*")
    a = ap.parse_args(argv)
    sw = load_sweep(a.sweep)
    names = a.configs or [c.name for c in sw.configs]
    print(TABLE.header())
    with cosim.Runner() as r:
        for cfg in names:
            sc = sw.scenario(cfg)
            tot = dict(plans=0, uturns=0, revisits=0, frames=0, exposed=0, missed=0)
            cover, c, first, acq, cal = [], [], [], [], np.zeros(2)
            for k in range(a.trials):
                ob = Flight()
                s = r.run(sc, world_seed(sw.seed, k), agent_seed(sw.seed, k, cfg), observers=[ob])
                for key in tot:
                    tot[key] += getattr(ob, key)
                T = s["sim_time_s"]
                cover.append(np.mean([len(f) for f in ob.flown.values()]) * 100.0 / max(T, 1e-9))
                c.extend(ob.c)
                first.append(ob.first_look if ob.first_look is not None else np.inf)
                acq.append(s["acquisition_time_s"] if s["acquisition_time_s"] is not None else np.inf)
                b = (s.get("belief") or {}).get("calibration") or {}
                cal += (b.get("predicted", 0.0), b.get("seen", 0))
            print(TABLE.row(cfg, tot["uturns"] / max(tot["plans"], 1), tot["revisits"] / max(tot["plans"], 1),
                            np.mean(cover), np.mean(c) if c else float("nan"), tot["exposed"] / max(tot["frames"], 1),
                            tot["missed"] / max(tot["exposed"], 1), np.median(first), np.median(acq),
                            cal[0] / cal[1] if cal[1] else float("nan")), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
