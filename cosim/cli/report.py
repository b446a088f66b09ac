"""``cosim report DB --out DIR`` (the report of a sweep's results store, written by :func:`cosim.report.report`)
and ``cosim report DB --compare A B [--metric time|custody|lost_time|losses|reacquire|error]`` (one paired
comparison, printed; with ``--out --baseline`` the metric of the track measures' heat map)."""

from __future__ import annotations

from pathlib import Path

from cosim.common.errors import UserError
from cosim.report import compare, format_compare, is_paired, load, report


def main_report(args) -> int:
    """``cosim report DB --out DIR`` and/or ``--compare A B``."""
    db = Path(args.db)
    if not db.exists():
        raise UserError("results store does not exist", file=str(db))
    if not args.out and not args.compare:
        raise UserError("give --out DIR (the report) or --compare A B", key="--out")
    metric = getattr(args, "metric", "time") or "time"
    if metric != "time":
        from cosim.report.custody import metric as track_metric

        track_metric(metric)  # an unknown name: exit 2 before anything is read
    if args.compare:
        data = {c.name: c for c in load(db)}
        for name in args.compare:
            if name not in data:
                raise UserError(f"no configuration {name!r} in the store (have: {', '.join(data)})", file=str(db),
                                key="--compare")
        a, b = (data[n] for n in args.compare)
        if not is_paired([a, b]):
            raise UserError("the two configurations' trials do not pair up (different master seeds or no trial "
                            "indices): compare them with the report's rank-sum test instead", file=str(db),
                            key="--compare")
        if metric == "time":
            print(format_compare(compare(a, b)))
        else:
            print(_compare_metric(db, args.compare, metric))
    k = int(getattr(args, "trajectories", 0) or 0)
    if k < 0:
        raise UserError(f"must be >= 0, got {k}", key="--trajectories")
    if k and not args.out:
        raise UserError("its figures go into OUT/trajectories: give --out DIR", key="--trajectories")
    for opt in ("baseline", "across", "best_by"):
        if getattr(args, opt, None) and not args.out:
            raise UserError("its tables and figures go into the report: give --out DIR", key="--" + opt.replace("_", "-"))
    if args.out:
        by = [k.strip() for k in (getattr(args, "best_by", None) or "").split(",") if k.strip()]
        res = report(db, args.out, test=getattr(args, "test", "auto"), baseline=getattr(args, "baseline", None),
                     across=getattr(args, "across", None), best_by=by, exclude=getattr(args, "exclude", []),
                     reference=getattr(args, "reference", []), metric=metric)
        print(f"report: {len(res['names'])} configurations ({'paired signed-rank' if res['paired'] else 'rank-sum'} "
              f"tests) -> {Path(args.out) / 'report.md'}")
    if k:
        from cosim.report.trajectory import slowest_trajectories

        figs = slowest_trajectories(db, Path(args.out) / "trajectories", k, legend=getattr(args, "legend", "below"))
        print(f"report: {len(figs)} trajectory figures -> {Path(args.out) / 'trajectories'}")
    return 0


def _compare_metric(db: Path, names: list[str], name: str) -> str:
    """``--compare A B --metric custody|lost_time|losses|reacquire|error``: the paired comparison on a track
    measure, as text."""
    from cosim.report.custody import check_metric, compare_metric, metric
    from cosim.report.loading import load_track
    from cosim.report.tables import format_compare_metric

    m = metric(name)
    tracks = {td.name: td for td in load_track(db)}
    a, b = (tracks[n] for n in names)
    check_metric(db, m, [a, b])
    r = compare_metric(a, b, m)
    if r["n"] == 0:
        raise UserError(f"no trial of {a.name!r} and {b.name!r} has it in both ({r['missing']} finished in both, "
                        f"{r['dropped']} failed or timed out in one)", file=str(db), key=m.key)
    return format_compare_metric(r)
