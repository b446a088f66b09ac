"""Step a trial and look at the UAVs' beliefs as it runs.

    python examples/step_and_look.py [--seed 4] [--every 5]

Every ``--every`` simulated seconds it prints, per UAV, the belief mass on the edge the target is
really on, the pmf's entropy and the UAV's most likely edge; the run ends with the summary line.
"""

from __future__ import annotations

import argparse

import numpy as np

import cosim
from cosim.engine import format_result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--every", type=float, default=5.0, help="simulated seconds between prints")
    ap.add_argument("--max-time", type=float, default=60.0)
    args = ap.parse_args(argv)

    sc = cosim.load_scenario(None, [f"sim.max_time_s={args.max_time}"])  # the built-in lab grid
    ticks = round(args.every / sc.sim.dt)
    with cosim.Simulation(sc, seed=args.seed) as sim:
        st = sim.reset()
        while sim.step(ticks):
            pmf = st.pmf  # (U, E) read-only view, valid until the next step
            h = -(np.where(pmf > 0, pmf * np.log(np.where(pmf > 0, pmf, 1.0)), 0.0)).sum(axis=1)
            cells = [f"UAV {i}: mass on target's edge {pmf[i, st.target_edge]:.3f}, entropy {h[i]:.2f} nats, "
                     f"best edge {int(pmf[i].argmax())}" for i in range(len(pmf))]
            print(f"t = {st.t:6.2f} s  target on edge {st.target_edge:3d} | " + " | ".join(cells))
        summary = sim.summary()
    print(format_result(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
