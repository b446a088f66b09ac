"""One markdown table of a study: per configuration its captures, median and quartiles, and its paired
comparison against a reference configuration (Hodges–Lehmann shift with its bootstrap 95 % interval,
one-sided signed-rank p, H1: the row is faster), plus the mean paired difference of the times (censored
trials at the limit) with a paired bootstrap 95 % interval. The tables of docs/results.md's eig section.

    python tools/study_table.py out/eig_downtown.db --ref A4D100P3Hel \
        --vs A4D100EigCMeas=A4D100P3Meas --vs A4D100EigMeas=A4D100P3Meas
    python tools/study_table.py out/eig_downtown.db --ref A4D100P3Hel --only A4D100EigCHel A4D100EigHel

    python tools/study_table.py out/canyon_monaco.db --pairs OnDiskHel:OffDiskHel OnObsMeas:OnObsHel

Rows without a reference (the reference itself, random search unless named with --vs) show no comparison.
``--pairs A:B ...`` prints instead, per pair, the share of identical pairs and the mean paired difference
with its bootstrap interval (the means tables of the canyon section).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from cosim.report import compare, load, mean_difference, pair_up
from cosim.report.tables import interval, markdown, quartile_range


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("db")
    ap.add_argument("--ref", help="the reference configuration")
    ap.add_argument("--pairs", nargs="*", metavar="A:B", help="mean paired differences of these pairs instead")
    ap.add_argument("--vs", action="append", default=[], metavar="CONFIG=REF", help="another reference for a row")
    ap.add_argument("--only", nargs="*", help="these configurations, in this order (default: all)")
    ap.add_argument("--title", default="config")
    args = ap.parse_args(argv)
    data = {c.name: c for c in load(args.db)}
    if args.pairs:
        rows = []
        for spec in args.pairs:
            a, _, b = spec.partition(":")
            for name in (a, b):
                if name not in data:
                    sys.exit(f"{args.db}: no configuration {name!r} (have: {', '.join(data)})")
            pr = pair_up(data[a], data[b])
            m, lo, hi = mean_difference(data[a], data[b])
            rows.append([f"{a} − {b}", f"{np.mean(pr.a == pr.b):.0%}",
                         f"{interval(m, lo, hi, unit='s')} ({pr.a.mean():.0f} vs {pr.b.mean():.0f} s)"])
        print(markdown(["comparison", "identical pairs", "mean A − B"], rows))
        return 0
    if not args.ref:
        ap.error("--ref is required (or --pairs)")
    refs = {}
    for spec in args.vs:
        name, _, ref = spec.partition("=")
        refs[name] = ref
    for name in [args.ref, *refs.values(), *refs]:
        if name not in data:
            sys.exit(f"{args.db}: no configuration {name!r} (have: {', '.join(data)})")
    rows = []
    for name in args.only or list(data):
        c = data[name]
        ref = refs.get(name, None if name == args.ref or c.random else args.ref)
        cells = [name, str(int(c.captured.sum())), *quartile_range(c.times), "", "", ""]
        if ref is not None:
            r = compare(c, data[ref])
            vs = "" if ref == args.ref else f" vs {ref}"
            cells[4] = f"{interval(r['hl_shift_s'], r['hl_lo_s'], r['hl_hi_s'])}{vs}"
            cells[5] = f"{r['p_a_faster']:.2g}"
            cells[6] = interval(*mean_difference(c, data[ref]))
        rows.append(cells)
    print(markdown([args.title, "captured", "median s", "q25–q75 s", "vs reference (HL, 95 %)", "p (faster)",
                    "mean A − B [95 %]"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
