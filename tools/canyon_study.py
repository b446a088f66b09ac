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

import numpy as np

from cosim.report import compare, load
from cosim.report.tables import interval, markdown
from cosim.study.store import ResultsStore

PAIRS = [("OnDiskHel", "OffDiskHel"), ("OffObsHel", "OffDiskHel"), ("OnObsHel", "OffDiskHel"),
         ("OnObsHelH25", "OnObsHel"), ("OnDiskMeas", "OffDiskMeas"), ("OffObsMeas", "OffDiskMeas"),
         ("OnObsMeas", "OffDiskMeas"), ("OffDiskMeas", "OffDiskHel"), ("OnDiskMeas", "OnDiskHel"),
         ("OnObsMeas", "OnObsHel")]


def _mean(values: list[float], spec: str) -> str:
    return f"{np.mean(values):{spec}}" if values else "—"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db")
    a = ap.parse_args(argv)
    per: dict[str, list[dict]] = {}
    with ResultsStore(a.db, create=False) as store:
        for batch in store.iter_rows(["config", "summary_json"]):
            for c, js in batch:
                if js:  # a trial that raised (status failed) has no summary
                    per.setdefault(c, []).append(json.loads(js))
    data = {c.name: c for c in load(a.db)}
    rows = []
    for name, c in data.items():
        runs = per.get(name, [])
        cap = sum(r["status"] == "captured" for r in runs)
        vis = [r["canyon"]["visible_share"] for r in runs if r.get("canyon") and r["canyon"]["visible_share"] is not None]
        up = [r["canyon"]["link_uptime"] for r in runs if r.get("canyon") and r["canyon"]["link_uptime"] is not None]
        lost = [sum(ag["messages_lost"] for ag in r["agents"]) / len(r["agents"]) / max(r["sim_time_s"], 1e-9) * 60
                for r in runs if r["agents"]]
        rows.append([name, len(runs), cap, f"{np.median(c.times):.1f}", _mean(vis, ".3f"), _mean(up, ".3f"),
                     _mean(lost, ".1f")])
    print(markdown(["config", "trials", "captured", "median s", "visible share", "link up-time",
                    "messages lost / UAV / min"], rows))
    print()
    rows = []
    for x, y in PAIRS:
        if x in data and y in data:
            r = compare(data[x], data[y])
            rows.append([f"{x} − {y}", interval(r["hl_shift_s"], r["hl_lo_s"], r["hl_hi_s"]),
                         f"{100 * r['shift_of_b_median']:+.0f} %", f"{r['p_a_faster']:.3g}", f"{r['p_two_sided']:.3g}"])
    print(markdown(["comparison", "HL shift s [95 %]", "% of B's median", "p (A faster)", "p two-sided"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
