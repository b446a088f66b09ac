"""Measure what a Rerun recording costs: bytes per UAV per simulated minute.

Synthetic but realistic state on the lab grid at the run loop's rates: ticks (poses, footprints,
comms) at ``--tick-hz``, particles + edge pmfs + scalars + one event at 1 Hz, a new planned path every
5 s. Budget: <= 2 MB per UAV per simulated minute.

    /work/venv/bin/python tools/viz_size.py [--uavs 4] [--particles 4000] [--minutes 10] [--tick-hz 4]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--particles", type=int, default=4000)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--tick-hz", type=float, default=4.0)
    ap.add_argument("--network", default="lab_grid")
    ap.add_argument("--keep", help="write the recording here instead of a temporary folder")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("COSIM_CACHE", str(Path(tmp) / "cache"))
        from cosim.world.cache import resolve_network
        from cosim.world.network import load_network
        from cosim.viz.recorder import Recorder

        net = load_network(resolve_network(args.network))
        path = Path(args.keep) if args.keep else Path(tmp) / "size.rrd"
        U, N = args.uavs, args.particles
        rng = np.random.default_rng(0)  # the synthetic state's own generator (the recorder draws none)
        x0, y0, x1, y1 = net.bbox
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        half = np.array([[-8, -6], [8, -6], [8, 6], [-8, 6]], dtype=float)
        seconds = args.minutes * 60.0
        n_ticks = int(round(seconds * args.tick_hz))
        every = max(1, int(round(args.tick_hz)))
        e_true = 0
        t0 = time.perf_counter()
        with Recorder(net, n_uavs=U, rrd_path=path) as rec:
            rec.log_map()
            for k in range(n_ticks + 1):
                t = k / args.tick_hz
                if k % every == 0 and rng.random() < 0.2:
                    e_true = int(rng.choice(net.successors(e_true)))
                txy = net.positions(np.array([e_true]), np.array([net.length[e_true] / 2]))[0]
                ang = 0.2 * t + 2 * np.pi * np.arange(U) / U
                uav = np.column_stack([c[0] + 40 * np.cos(ang), c[1] + 40 * np.sin(ang), np.full(U, 20.0)])
                fp = uav[:, None, :2] + half[None]
                links = [(i, j) for i in range(U) for j in range(i + 1, U)
                         if np.hypot(*(uav[i, :2] - uav[j, :2])) < 70.0]
                rec.log_tick(t, target_xy=txy, target_heading=0.0, uav_xyz=uav, footprints=fp, links=links)
                if k % every:
                    continue
                ent, mass = np.zeros(U), np.zeros(U)
                for i in range(U):
                    near = rng.random(N) < 0.5
                    e = np.where(near, e_true, rng.integers(0, net.n_edges, N))
                    s = rng.uniform(0, net.length[e])
                    w = rng.random(N)
                    w /= w.sum()
                    pmf = np.bincount(e, weights=w, minlength=net.n_edges)
                    rec.log_particles(t, i, net.positions(e, s), w)
                    rec.log_pmf(t, i, pmf)
                    nz = pmf[pmf > 0]
                    ent[i] = -(nz * np.log(nz)).sum()
                    mass[i] = pmf[e_true]
                    if k % (5 * every) == 0:
                        rec.log_paths(t, i, rng.integers(0, net.n_edges, 6))
                rec.log_scalars(t, entropy=ent, true_edge_mass=mass, disagreement=float(mass.std()))
                rec.log_event(t, f"fusion {k // every}")
        wall = time.perf_counter() - t0
        size = path.stat().st_size
        per = size / U / args.minutes
        print(f"{args.network}: {net.n_edges} edges; {U} UAVs x {N} particles; {args.minutes:g} simulated min; "
              f"ticks {args.tick_hz:g} Hz, particles/pmf 1 Hz")
        print(f"file {size / 1e6:.2f} MB -> {per / 1e6:.3f} MB per UAV per simulated minute "
              f"(budget 2 MB); logging took {wall:.1f} s")


if __name__ == "__main__":
    main()
