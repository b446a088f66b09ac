"""An observer of your own: collect a trace of the trial and write it as CSV.

    python examples/trace_observer.py [--seed 7] [--out trace.csv]

At every camera frame it records the time, the target's position and edge, each UAV's position and
the mass its belief puts on the target's edge; fusion events are counted per UAV. Observers only read
``sim.state``: recording a trace cannot change the trial (the summary is the same with or without it).
"""

from __future__ import annotations

import argparse
import csv

import cosim


class Trace(cosim.Observer):
    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.fusions: dict[int, int] = {}

    def on_camera(self, sim, frame) -> None:
        st = sim.state
        row = {"t_s": frame.t, "target_x": st.target.x, "target_y": st.target.y, "target_edge": st.target_edge}
        for i, (x, y, _z) in enumerate(st.uav_xyz):
            row[f"uav{i}_x"], row[f"uav{i}_y"] = float(x), float(y)
            row[f"uav{i}_true_edge_mass"] = float(st.pmf[i, st.target_edge]) if st.pmf is not None else None
            row[f"uav{i}_z"] = int(frame.z[i])
        self.rows.append(row)

    def on_comms(self, sim, msgs, fused) -> None:
        for i in fused.nonzero()[0]:
            self.fusions[int(i)] = self.fusions.get(int(i), 0) + 1

    def on_end(self, sim, summary) -> None:
        print(f"trace: {len(self.rows)} frames, fusion ticks per UAV {self.fusions}, status {summary['status']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="trace.csv")
    args = ap.parse_args(argv)
    trace = Trace()
    summary = cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=60"]), args.seed, observers=[trace])
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(trace.rows[0]))
        w.writeheader()
        w.writerows(trace.rows)
    print(f"wrote {len(trace.rows)} rows to {args.out}; acquisition at {summary['acquisition_time_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
