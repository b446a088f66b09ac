"""The urban-canyon study's tables (docs/results.md, "Urban canyon") from its results store.

    cosim sweep sweeps/canyon_monaco.toml --db out/canyon_monaco.db
    python tools/canyon_study.py out/canyon_monaco.db

Per configuration: trials, captured, median time (censored at 900 s), the mean visible share of the road
under the footprints, the link up-time (pairs within the radius whose link held, over comms ticks) and the
messages lost per UAV per minute; then the paired comparisons (HL shift, bootstrap interval, signed-rank p).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.report import compare, load  # noqa: E402
from cosim.study.store import ResultsStore  # noqa: E402

PAIRS = [("OnDiskHel", "OffDiskHel"), ("OffObsHel", "OffDiskHel"), ("OnObsHel", "OffDiskHel"),
         ("OnObsHelH25", "OnObsHel"), ("OnDiskMeas", "OffDiskMeas"), ("OffObsMeas", "OffDiskMeas"),
         ("OnObsMeas", "OffDiskMeas"), ("OffDiskMeas", "OffDiskHel"), ("OnDiskMeas", "OnDiskHel"),
         ("OnObsMeas", "OnObsHel")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db")
    a = ap.parse_args(argv)
    per: dict[str, list[dict]] = {}
    with ResultsStore(a.db, create=False) as store:
        for batch in store.iter_rows(["config", "summary_json"]):
            for c, js in batch:
                per.setdefault(c, []).append(json.loads(js) if isinstance(js, str) else js)
    data = {c.name: c for c in load(a.db)}
    print("| config | trials | captured | median s | visible share | link up-time | messages lost / UAV / min |")
    print("|---|---|---|---|---|---|---|")
    for name, c in data.items():
        rows = per[name]
        cap = sum(r["status"] == "captured" for r in rows)
        vis = [r["canyon"]["visible_share"] for r in rows if r.get("canyon") and r["canyon"]["visible_share"] is not None]
        up = [r["canyon"]["link_uptime"] for r in rows if r.get("canyon") and r["canyon"]["link_uptime"] is not None]
        lost = [sum(ag["messages_lost"] for ag in r["agents"]) / len(r["agents"]) / max(r["sim_time_s"], 1e-9) * 60
                for r in rows if r["agents"]]
        fmt = lambda v, f: f.format(np.mean(v)) if v else "—"  # noqa: E731
        print(f"| {name} | {len(rows)} | {cap} | {np.median(c.times):.1f} | {fmt(vis, '{:.3f}')} | "
              f"{fmt(up, '{:.3f}')} | {fmt(lost, '{:.1f}')} |")
    print()
    print("| comparison | HL shift s [95 %] | % of B's median | p (A faster) | p two-sided |")
    print("|---|---|---|---|---|")
    for x, y in PAIRS:
        if x in data and y in data:
            r = compare(data[x], data[y])
            print(f"| {x} − {y} | {r['hl_shift_s']:+.1f} [{r['hl_lo_s']:+.1f}, {r['hl_hi_s']:+.1f}] | "
                  f"{100 * r['shift_of_b_median']:+.0f} % | {r['p_a_faster']:.3g} | {r['p_two_sided']:.3g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
