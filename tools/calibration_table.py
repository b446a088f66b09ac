"""The exact calibration of each configuration's beliefs (``belief.calibration``, docs/method.md "Calibration"),
summed over a store's trials, for docs/results.md.

    python tools/calibration_table.py out/fusion_downtown.db out/fusion_channel_downtown.db [--markdown]

Per configuration (over every store given; a configuration name must be in one store only): the trials, the
predicted mass P = Σ C_t and the sightings S = Σ I_t under the UAVs' own footprints up to each UAV's stopping
time, the ratio P / S with its 95 % interval P / (S ± 1.96 √V) (:func:`cosim.belief.calibration.interval`) and
the z score (S − P) / √V (negative: over-confident). Configurations without a filter (random search) are left out.
"""

from __future__ import annotations

import argparse
import json

from cosim.belief.calibration import interval
from cosim.study.store import ResultsStore


def sums(dbs: list[str]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for db in dbs:
        with ResultsStore(db, create=False) as store:
            rows = store.select(["config", "summary_json"], statuses=("captured", "censored"))
        for cfg, js in rows:
            c = (json.loads(js) if js else {}).get("belief", {}).get("calibration")
            if not c:
                continue
            d = out.setdefault(cfg, {"n": 0, "P": 0.0, "S": 0.0, "V": 0.0, "frames": 0, "db": db})
            if d["db"] != db:
                raise SystemExit(f"configuration {cfg} is in both {d['db']} and {db}")
            d["n"] += 1
            d["P"] += c["predicted"]
            d["S"] += c["seen"]
            d["V"] += c["variance"]
            d["frames"] += c["frames"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db", nargs="+")
    ap.add_argument("--markdown", action="store_true", help="a markdown table")
    a = ap.parse_args(argv)
    rows = sums(a.db)
    if a.markdown:
        print("| configuration | trials | predicted P | seen S | P / S [95 %] | z |")
        print("|---|---|---|---|---|---|")
    for cfg in sorted(rows):
        d = rows[cfg]
        iv = interval(d["P"], d["S"], d["V"])
        r = "—" if iv["ratio"] is None else f"{iv['ratio']:.2f} [{iv['ratio_lo']:.2f}, {iv['ratio_hi']:.2f}]"
        z = "—" if iv["z_score"] is None else f"{iv['z_score']:+.1f}"
        if a.markdown:
            print(f"| {cfg} | {d['n']} | {d['P']:.1f} | {d['S']:.0f} | {r} | {z} |")
        else:
            print(f"{cfg:16s} n={d['n']:4d} frames={d['frames']:8d} P={d['P']:8.1f} S={d['S']:6.0f} P/S={r:22s} "
                  f"z={z}{'' if iv['calibrated'] else '  (not calibrated)'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
