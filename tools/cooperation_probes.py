"""The measurements behind docs/results.md's "why sharing buys nothing here" (downtown city, A4D100P3).

    python tools/cooperation_probes.py belief [--trials 30]   # mass on the true edge, entropy: none vs sharing
    python tools/cooperation_probes.py spread [--trials 30]   # UAV spread and coverage: herding?
    python tools/cooperation_probes.py alpha0 [--trials 60]   # the same comparison without false positives
    python tools/cooperation_probes.py tails DB [--rrd-dir D] # the five slowest trials vs five around the median

All use the paired trials of sweeps/fusion_downtown.toml (its seeds); ``belief`` and ``spread`` look at the
first 120 s only. ``tails`` reads the study's results store to find the slowest trials of A4D100P3Hel and
re-runs them (with recordings into --rrd-dir if given). They are tracing observers: nothing changes the
trials they watch.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

import cosim
from cosim.report import hl_interval, hodges_lehmann
from cosim.study.store import ResultsStore
from cosim.study.sweep import agent_seed, load_sweep, world_seed

ROOT = Path(__file__).resolve().parents[1]

SWEEP = ROOT / "sweeps" / "fusion_downtown.toml"


class Belief(cosim.Observer):
    def __init__(self):
        self.mass, self.ent = [], []

    def on_camera(self, sim, fr):
        st = sim.state
        if fr.t > 120 or st.pmf is None:
            return
        p = st.pmf
        self.mass.append(float(p[:, st.target_edge].mean()) * int(sim.net.in_area.sum()))
        self.ent.append(float(np.mean(-(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0)).sum(axis=1))))


class Spread(cosim.Observer):
    def __init__(self):
        self.d, self.close, self.cells = [], [], set()

    def on_camera(self, sim, fr):
        if fr.t > 120:
            return
        xy = np.asarray(fr.xy)
        D = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
        iu = np.triu_indices(len(xy), 1)
        self.d.append(D[iu].mean())
        self.close.append(int((D[iu] < 60).sum()))
        self.cells.update((int(x // 25), int(y // 25)) for x, y in xy)


class Tail(cosim.Observer):
    def __init__(self):
        self.rows = []

    def on_camera(self, sim, fr):
        st = sim.state
        e = st.target_edge
        d = np.hypot(st.uav_xyz[:, 0] - st.target.x, st.uav_xyz[:, 1] - st.target.y).min()
        self.rows.append((not sim.net.in_area[e], float(st.pmf[:, e].mean()) * int(sim.net.in_area.sum()),
                          bool((st.pmf[:, e] == 0).all()), d))


def _runs(sw, cfg, n, make, runner, max_time_s=None):
    sc = sw.scenario(cfg)
    if max_time_s is not None:
        sc.sim.max_time_s = max_time_s
    out = []
    for k in range(n):
        ob = make()
        s = runner.run(sc, world_seed(sw.seed, k), agent_seed(sw.seed, k, cfg), observers=[ob])
        out.append((ob, s))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("probe", choices=("belief", "spread", "alpha0", "tails"))
    ap.add_argument("db", nargs="?", help="tails: the fusion_downtown results store")
    ap.add_argument("--trials", type=int, default=None)
    ap.add_argument("--rrd-dir")
    a = ap.parse_args(argv)
    with cosim.Runner() as r:
        if a.probe in ("belief", "spread"):
            sw = load_sweep(SWEEP)
            cls = Belief if a.probe == "belief" else Spread
            res = {cfg: _runs(sw, cfg, a.trials or 30, cls, r, 120.0) for cfg in
                   ("A4D100P3None", "A4D100P3Cent", "A4D100P3Hel", "A4D100P3Meas")}
            for cfg, runs in res.items():
                if cls is Belief:
                    m = np.array([np.mean(o.mass) for o, _ in runs])
                    base = np.array([np.mean(o.mass) for o, _ in res["A4D100P3None"]])
                    p = wilcoxon(m, base).pvalue if cfg != "A4D100P3None" else float("nan")
                    print(f"{cfg}: mass on the true edge {m.mean():.2f}x uniform, entropy "
                          f"{np.mean([np.mean(o.ent) for o, _ in runs]):.2f} nats, vs none p = {p:.3g}")
                else:
                    print(f"{cfg}: mean pairwise distance {np.mean([np.mean(o.d) for o, _ in runs]):.0f} m, pairs "
                          f"within 60 m per frame {np.mean([np.mean(o.close) for o, _ in runs]):.2f}, 25 m cells "
                          f"visited {np.mean([len(o.cells) for o, _ in runs]):.0f}")
        elif a.probe == "alpha0":
            sw = load_sweep(SWEEP, ["camera.alpha=0.0"])
            t = {}
            for cfg in ("A4D100P3None", "A4D100P3Hel", "A4D100P3Cent"):
                t[cfg] = np.array([s["acquisition_time_s"] if s["captured"] else 900.0
                                   for _, s in _runs(sw, cfg, a.trials or 60, cosim.Observer, r)])
            for cfg in ("A4D100P3Hel", "A4D100P3Cent"):
                d = t[cfg] - t["A4D100P3None"]
                lo, hi = hl_interval(d, B=1000)
                print(f"{cfg} vs none (alpha 0): medians {np.median(t[cfg]):.1f} / {np.median(t['A4D100P3None']):.1f} s, "
                      f"HL {hodges_lehmann(d):+.1f} [{lo:+.1f}, {hi:+.1f}] s, p (faster) "
                      f"{wilcoxon(t['A4D100P3None'], t[cfg], alternative='greater').pvalue:.3g}")
        else:
            if not a.db:
                ap.error("tails needs the fusion_downtown results store")
            sw = load_sweep(SWEEP)
            cfg = "A4D100P3Hel"
            with ResultsStore(a.db, create=False) as store:
                rows = store.select(["trial"], config=cfg, order_by="sim_time_s")
            groups = {"slowest five": [k for (k,) in rows[-5:]],
                      "five around the median": [k for (k,) in rows[len(rows) // 2 - 2:len(rows) // 2 + 3]]}
            sc = sw.scenario(cfg)
            for label, ks in groups.items():
                for k in ks:
                    ob = Tail()
                    rrd = str(Path(a.rrd_dir) / f"{cfg}-trial{k}.rrd") if a.rrd_dir and label.startswith("slow") else None
                    s = cosim.run_trial(sc, world_seed(sw.seed, k), agent_seed(sw.seed, k, cfg), rrd=rrd,
                                        observers=[ob], runner=r)
                    x = np.array(ob.rows, dtype=float)
                    print(f"{label}: trial {k}, {s['sim_time_s']:.0f} s, target in the margin {100 * x[:, 0].mean():.0f} % "
                          f"of frames, true-edge mass {x[:, 1].mean():.2f}x uniform, no particle on the true edge "
                          f"{100 * x[:, 2].mean():.0f} %, nearest UAV {x[:, 3].mean():.0f} m, false positives "
                          f"{sum(g['false_positives'] for g in s['agents'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
