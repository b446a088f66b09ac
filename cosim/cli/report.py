"""``cosim report DB --out DIR`` (the report of a sweep's results store, written by :func:`cosim.report.report`)
and ``cosim report DB --compare A B`` (one paired comparison, printed)."""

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
        print(format_compare(compare(a, b)))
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
                     reference=getattr(args, "reference", []))
        print(f"report: {len(res['names'])} configurations ({'paired signed-rank' if res['paired'] else 'rank-sum'} "
              f"tests) -> {Path(args.out) / 'report.md'}")
    if k:
        from cosim.report.trajectory import slowest_trajectories

        figs = slowest_trajectories(db, Path(args.out) / "trajectories", k, legend=getattr(args, "legend", "below"))
        print(f"report: {len(figs)} trajectory figures -> {Path(args.out) / 'trajectories'}")
    return 0

