"""``cosim report DB --out DIR``: the report of a sweep's results store (computed by :mod:`cosim.report.stats`)."""

from __future__ import annotations

from pathlib import Path

from cosim.common.errors import UserError
from cosim.report.stats import report


def main_report(args) -> int:
    """``cosim report DB --out DIR``."""
    db = Path(args.db)
    if not db.exists():
        raise UserError("results store does not exist", file=str(db))
    res = report(db, args.out)
    print(f"report: {len(res['names'])} configurations -> {Path(args.out) / 'report.md'}")
    return 0
