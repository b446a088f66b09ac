"""The paper's Fig. 7/8 claims, point by point, on a sweep of sweeps/paper_fig7.toml (paired tests).

    python tools/fig7_claims.py out/paper_fig7.db [--report-dir out/paper_fig7]

(1) more agents, (2) longer comm range, (3) longer horizons shorten acquisition; (4) every informed
configuration beats the random search of its team size; (5) A6D100P5 beats most configurations but not
A6D20P1 (compared among same-size teams); (6) KS rejects exponential and geometric fits (from the
report's ks.csv when --report-dir is given). Each family: how many comparisons are significant at 5 %
(one-tailed signed-rank on paired trials, Holm-corrected within the family), and the median HL shift
as a fraction of the slower configuration's median.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from cosim.report import ALPHA, compare, holm, load
from cosim.report.tables import interval, markdown


def family(data, pairs, title):
    rows = [compare(data[a], data[b], B=400) for a, b in pairs if a in data and b in data]
    if not rows:
        return
    adj = holm(np.array([r["p_a_faster"] for r in rows]))
    sig = int((adj < ALPHA).sum())
    raw = int((np.array([r["p_a_faster"] for r in rows]) < ALPHA).sum())
    rel = np.array([r["shift_of_b_median"] for r in rows])
    print(f"\n**{title}**: {sig} of {len(rows)} significant after Holm ({raw} uncorrected); median shift "
          f"{100 * np.median(rel):+.0f} % of the slower one's median (range {100 * rel.min():+.0f} to {100 * rel.max():+.0f} %)\n")
    print(markdown(["A (faster?)", "B", "median A / B s", "HL shift A − B s [95 % CI]", "p (A faster)", "Holm"],
                   ([r["a"], r["b"], f"{r['median_a_s']:.1f} / {r['median_b_s']:.1f}",
                     interval(r["hl_shift_s"], r["hl_lo_s"], r["hl_hi_s"]), f"{r['p_a_faster']:.3g}", f"{h:.3g}"]
                    for r, h in zip(rows, adj)), right=range(2, 6)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db")
    ap.add_argument("--report-dir")
    args = ap.parse_args(argv)
    data = {c.name: c for c in load(args.db)}
    A, D, P = (2, 4, 6), (5, 20, 100), (1, 3, 5)
    family(data, [(f"A{a2}D{d}P{p}", f"A{a1}D{d}P{p}") for d in D for p in P for a1, a2 in ((2, 4), (4, 6))],
           "(1) more agents: A4 vs A2 and A6 vs A4, same comm range and horizon")
    family(data, [(f"A{a}D100P{p}", f"A{a}D5P{p}") for a in A for p in P],
           "(2) longer comm range: D100 vs D5, same team and horizon")
    family(data, [(f"A{a}D{d}P{p2}", f"A{a}D{d}P1") for a in A for d in D for p2 in (3, 5)],
           "(3) longer horizon: P3 and P5 vs P1, same team and comm range")
    family(data, [(f"A{a}D{d}P{p}", f"A{a}Rand") for a in A for d in D for p in P],
           "(4) informed vs the random search of the same team size")
    family(data, [("A6D100P5", f"A6D{d}P{p}") for d in D for p in P if (d, p) != (100, 5)],
           "(5) A6D100P5 vs the other 6-UAV configurations (the paper: better than most, not than A6D20P1)")
    if args.report_dir:
        with open(Path(args.report_dir) / "ks.csv") as fh:
            ks = list(csv.DictReader(fh))
        e = sum(r["exp_reject"] == "1" for r in ks)
        g = sum(r["geom_reject"] == "1" for r in ks)
        print(f"\n**(6) KS goodness of fit** (parametric bootstrap): exponential rejected for {e} of {len(ks)} "
              f"configurations, geometric for {g} of {len(ks)} at 5 %.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
