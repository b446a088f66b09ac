"""The information half-life of a look (docs/results.md, "When cooperation pays"): how long a street a UAV has
seen stays empty of target mass in the true posterior, per map and target speed (cosim.study.halflife).

    python tools/half_life.py --network grid9 --network aguascalientes_downtown --speeds 0.2 1 2 4

Prints a markdown table (and --json FILE writes the curves). The paper's camera (α 0.01, β 0.05) and the
filters' speed noise (1 m/s per √s) unless given.
"""

from __future__ import annotations

import argparse
import json
import time

import cosim
from cosim.study.halflife import information_half_life
from cosim.report.tables import markdown
from cosim.world.cache import scenario_network
from cosim.world.network import load_network


def _s(x) -> str:
    return "> horizon" if x is None else f"{x:.0f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", action="append", help="a network name (repeatable; default grid9)")
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.2, 1.0, 2.0, 4.0], help="target max speeds, m/s")
    ap.add_argument("--probes", type=int, default=16)
    ap.add_argument("--particles", type=int, default=50_000)
    ap.add_argument("--horizon", type=float, default=3600.0, help="censoring time, s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write every result, with its deficit curve, to this file")
    a = ap.parse_args(argv)
    rows, out = [], []
    for name in a.network or ["grid9"]:
        sc = cosim.load_scenario(None, [f"network.name={name}"])
        net = load_network(scenario_network(sc))
        for v in a.speeds:
            t0 = time.perf_counter()
            r = information_half_life(net, v, alpha=sc.camera.alpha, beta=sc.camera.beta,
                                      speed_noise_mps=sc.filter.speed_noise_mps, probes=a.probes,
                                      particles=a.particles, horizon_s=a.horizon, seed=a.seed)
            r["network"], r["wall_s"] = name, time.perf_counter() - t0
            out.append(r)
            p = r["probe_half_life_s"]
            rows.append([name, f"{v:g}", f"{r['street_length_m']:.0f}", _s(r["half_life_s"]),
                         f"{_s(p['median'])} [{_s(p['q25'])}, {_s(p['q75'])}]", _s(r["t90_s"]),
                         f"{r['wall_s']:.1f}"])
    print(markdown(["network", "target speed (m/s)", "median street edge (m)", "half-life (s)",
                    "per street: median [q25, q75] (s)", "90 % refilled (s)", "wall (s)"], rows))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
