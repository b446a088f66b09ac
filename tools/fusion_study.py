"""Tables of a fusion-rule study (sweeps/fusion_*.toml) for docs/results.md.

    python tools/fusion_study.py out/fusion_downtown.db [out/fusion_channel_downtown.db ...]

Several stores of the same worlds (the same master seed and base: sweeps/fusion_channel_*.toml beside
sweeps/fusion_*.toml) are read as one: trial k pairs with trial k across them.

Per configuration: paired trials, capture rate, median and quartiles of the time to acquisition
(censored at sim.max_time_s), the median first localisation, messages and bytes per UAV; then, per comm
radius, every rule against ``none`` on the paired trials: the Hodges-Lehmann shift with its bootstrap
95 % interval, as a fraction of none's median, and the one-tailed signed-rank p (rule faster), with
Holm's correction over the non-centralised rules; and each configuration's exact calibration (P / S of
``belief.calibration``, tools/calibration_table.py).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from calibration_table import sums
from cosim.belief.calibration import interval as calibration_interval
from cosim.report import compare, holm, load
from cosim.report.tables import interval, markdown, quartile_range
from cosim.study.store import ResultsStore

RULES = {"Hel": "hellinger", "HelJ": "hellinger_joint", "Geo": "geometric", "Chan": "channel", "Meas": "measurements",
         "Cent": "centralized", "None": "none"}
NAN = float("nan")


def extras(db: str) -> dict[str, dict[str, float]]:
    """Per configuration: median localized time, mean messages and bytes per UAV (from the summaries)."""
    out: dict[str, dict[str, list]] = {}
    with ResultsStore(db, create=False) as store:
        rows = store.select(["config", "localized_time_s", "summary_json"], statuses=("captured", "censored"))
    for cfg, loc, js in rows:
        d = out.setdefault(cfg, {"loc": [], "msg": [], "bytes": [], "loc_n": 0, "n": 0})
        d["n"] += 1
        if loc is not None:
            d["loc"].append(loc)
        s = json.loads(js) if js else {}
        ag = s.get("agents") or []
        if ag:
            d["msg"].append(np.mean([a["messages_sent"] for a in ag]))
            d["bytes"].append(np.mean([a["bytes_sent"] for a in ag]))
    return {k: {"localized_frac": len(v["loc"]) / max(1, v["n"]),
                "localized_median_s": float(np.median(v["loc"])) if v["loc"] else NAN,
                "messages_per_uav": float(np.mean(v["msg"])) if v["msg"] else NAN,
                "kbytes_per_uav": float(np.mean(v["bytes"])) / 1e3 if v["bytes"] else NAN}
            for k, v in out.items()}


def _ratio(iv) -> str:
    if not iv or iv["ratio"] is None:
        return "—"
    return f"{iv['ratio']:.2f} [{iv['ratio_lo']:.2f}, {iv['ratio_hi']:.2f}]"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("db", nargs="+")
    args = ap.parse_args(argv)
    data = {c.name: c for db in args.db for c in load(db)}
    ex = {k: v for db in args.db for k, v in extras(db).items()}
    cal = {k: calibration_interval(v["P"], v["S"], v["V"]) for k, v in sums(args.db).items()}
    rows = []
    for name, c in data.items():
        e = ex.get(name, {})
        rows.append([name, c.times.size, f"{100 * c.captured.mean():.0f} %", *quartile_range(c.times),
                     f"{100 * e.get('localized_frac', NAN):.0f} %", f"{e.get('localized_median_s', NAN):.1f}",
                     f"{e.get('messages_per_uav', NAN):.0f}", f"{e.get('kbytes_per_uav', NAN):.0f}",
                     _ratio(cal.get(name))])
    print(markdown(["configuration", "n", "captured", "median s", "q25–q75 s", "localized (≥ 0.5 on the true edge)",
                    "median first localisation s", "messages / UAV", "kB / UAV", "calibration P / S [95 %]"], rows,
                   right=range(1, 10)))
    for radius in sorted({n.split("P")[0] for n in data if "None" in n}):
        none = data.get(f"{radius}P3None")
        if none is None:
            continue
        rows = []
        for short, rule in RULES.items():
            c = data.get(f"{radius}P3{short}")
            if c is None or short == "None":
                continue
            rows.append((rule, compare(c, none)))
        for other in ("A4Rand",):
            if other in data:
                rows.append(("random search", compare(data[other], none)))
        fam = [i for i, (rule, _) in enumerate(rows) if rule not in ("centralized", "random search")]
        adj = holm(np.array([rows[i][1]["p_a_faster"] for i in fam]))
        p_holm = {i: a for i, a in zip(fam, adj)}
        print(f"\n{radius} (comm radius {radius[3:]} % of the map): each rule against `none`, paired trials\n")
        print(markdown(["rule", "pairs", "median s (none)", "HL shift s [95 % CI]", "shift / none's median",
                        "p (rule faster)", "p Holm"],
                       ([rule, r["n"], f"{r['median_a_s']:.1f} ({r['median_b_s']:.1f})",
                         interval(r["hl_shift_s"], r["hl_lo_s"], r["hl_hi_s"]), f"{100 * r['shift_of_b_median']:+.0f} %",
                         f"{r['p_a_faster']:.3g}", f"{p_holm[i]:.3g}" if i in p_holm else "—"]
                        for i, (rule, r) in enumerate(rows)), right=range(1, 7)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
