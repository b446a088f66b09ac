"""The results store: every trial of a sweep as a row in SQLite (the only module of cosim that speaks SQL).

Tables ``meta`` (the sweep's identity), ``configs`` (one row per configuration) and ``trials`` (one row per
trial: seeds, status, times, the summary JSON); see docs/sweeps.md. Reading: :meth:`ResultsStore.select`
(chosen columns of the trials, filtered by configuration and status), :meth:`ResultsStore.iter_rows` (all of
them, in batches), :func:`read_outcomes` (what the report loads, as arrays); and the export to CSV or Parquet.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from cosim.common.errors import UserError

_COLUMNS = [
    # name, SQL type
    ("config", "TEXT NOT NULL"), ("trial", "INTEGER NOT NULL"),
    ("master_seed", "INTEGER"), ("world_seed", "INTEGER"), ("agent_seed", "INTEGER"),
    ("status", "TEXT NOT NULL"), ("captured", "INTEGER"),
    ("acquisition_time_s", "REAL"), ("localized_time_s", "REAL"), ("sim_time_s", "REAL"),
    ("max_time_s", "REAL"), ("steps", "INTEGER"), ("wall_time_s", "REAL"), ("real_time_factor", "REAL"),
    ("error", "TEXT"), ("code_version", "TEXT"), ("scenario_hash", "TEXT"), ("sweep_hash", "TEXT"),
    ("worker", "TEXT"), ("attempts", "INTEGER"), ("finished_at", "REAL"), ("summary_json", "TEXT"),
]
COLUMN_NAMES = [c for c, _ in _COLUMNS]
_CONFIG_COLUMNS = [("name", "TEXT PRIMARY KEY"), ("position", "INTEGER"), ("agents", "INTEGER"),
                   ("planner", "TEXT"), ("horizon_edges", "INTEGER"), ("comm_radius_frac", "REAL"),
                   ("comm_radius_m", "REAL"), ("camera_rate_hz", "REAL"), ("max_time_s", "REAL"),
                   ("overrides_json", "TEXT"), ("scenario_json", "TEXT")]


def _num(v: Any) -> float | None:
    return None if v is None else float(v)


class ResultsStore:
    """The SQLite results store: ``meta``, ``configs`` and ``trials`` tables (see ``docs/sweeps.md``).

    One connection, WAL journal; every :meth:`put` is its own transaction, so a killed sweep loses
    only the trials in flight.
    """

    SCHEMA_VERSION = 1

    def __init__(self, path: str | os.PathLike, *, create: bool = True):
        self.path = Path(path)
        if not create and not self.path.exists():
            raise UserError("results store does not exist", file=str(self.path))
        if create:
            from cosim.common.atomic import prepare_parent

            prepare_parent(self.path, key="--db")
        try:
            self.conn = sqlite3.connect(str(self.path), timeout=30.0)
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            if create:
                self._create()
            else:
                self.conn.execute("SELECT 1 FROM trials LIMIT 1")
        except sqlite3.DatabaseError as exc:
            raise UserError(f"not a cosim results store ({exc})", file=str(self.path)) from None

    def _create(self) -> None:
        with self.conn:
            self.conn.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            cols = ", ".join(f"{n} {t}" for n, t in _CONFIG_COLUMNS)
            self.conn.execute(f"CREATE TABLE IF NOT EXISTS configs ({cols})")
            cols = ", ".join(f"{n} {t}" for n, t in _COLUMNS)
            self.conn.execute(f"CREATE TABLE IF NOT EXISTS trials ({cols}, PRIMARY KEY (config, trial))")

    def close(self) -> None:
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ meta
    def meta(self) -> dict[str, str]:
        return dict(self.conn.execute("SELECT key, value FROM meta"))

    def set_meta(self, values: dict[str, Any]) -> None:
        with self.conn:
            self.conn.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)",
                                  [(k, str(v)) for k, v in values.items()])

    def put_configs(self, rows: list[dict[str, Any]]) -> None:
        names = [n for n, _ in _CONFIG_COLUMNS]
        with self.conn:
            self.conn.executemany(
                f"INSERT OR REPLACE INTO configs ({', '.join(names)}) VALUES ({', '.join('?' * len(names))})",
                [tuple(r.get(n) for n in names) for r in rows])

    def configs(self) -> list[dict[str, Any]]:
        cur = self.conn.execute("SELECT * FROM configs ORDER BY position, name")
        names = [d[0] for d in cur.description]
        return [dict(zip(names, r)) for r in cur]

    # ------------------------------------------------------------ rows
    def done(self) -> dict[tuple[str, int], tuple[int, int, str]]:
        """(config, trial) -> (world_seed, agent_seed, scenario_hash) of every stored row."""
        return {(c, t): (w, a, h) for c, t, w, a, h in
                self.conn.execute("SELECT config, trial, world_seed, agent_seed, scenario_hash FROM trials")}

    def put(self, row: dict[str, Any]) -> None:
        """Insert (or replace) one trial row, in its own transaction."""
        self.put_many([row])

    def put_many(self, rows: list[dict[str, Any]]) -> None:
        """Insert (or replace) rows in one transaction (missing columns are NULL)."""
        with self.conn:
            self.conn.executemany(
                f"INSERT OR REPLACE INTO trials ({', '.join(COLUMN_NAMES)}) "
                f"VALUES ({', '.join('?' * len(COLUMN_NAMES))})", [tuple(r.get(c) for c in COLUMN_NAMES) for r in rows])

    def count(self, *, status: str | None = None) -> int:
        """Stored rows (of one ``status`` if given)."""
        if status is None:
            return self.conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        return self.conn.execute("SELECT COUNT(*) FROM trials WHERE status=?", (status,)).fetchone()[0]

    def row_seeds(self, config: str, trial: int) -> tuple[int, int, str] | None:
        """(world_seed, agent_seed, status) of one stored row, or None."""
        return self.conn.execute("SELECT world_seed, agent_seed, status FROM trials WHERE config=? AND trial=?",
                                 (config, int(trial))).fetchone()

    def outcome_rows(self) -> list[tuple]:
        """(config, status, captured, acquisition_time_s, max_time_s, sim_time_s, trial, master_seed) of
        every row."""
        return self.select(["config", "status", "captured", "acquisition_time_s", "max_time_s", "sim_time_s",
                            "trial", "master_seed"])

    def select(self, columns: list[str], *, config: str | None = None, statuses: Iterable[str] | None = None,
               order_by: str | None = None) -> list[tuple]:
        """Rows of the trials table, one tuple of ``columns`` each (names from :data:`COLUMN_NAMES`).

        Parameters
        ----------
        columns : the columns, in this order.
        config : only this configuration's rows.
        statuses : only rows with one of these statuses (e.g. ``("captured", "censored")``).
        order_by : a column to sort by (ascending); default: the order rows were stored in.
        """
        unknown = [c for c in [*columns, *([order_by] if order_by else [])] if c not in COLUMN_NAMES]
        if unknown or not columns:
            raise ValueError(f"not columns of the trials table: {unknown or columns}")
        where, args = [], []
        if config is not None:
            where.append("config=?")
            args.append(config)
        if statuses is not None:
            statuses = list(statuses)
            where.append(f"status IN ({', '.join('?' * len(statuses))})")
            args += statuses
        sql = f"SELECT {', '.join(columns)} FROM trials"
        if where:
            sql += " WHERE " + " AND ".join(where)
        if order_by:
            sql += f" ORDER BY {order_by}"
        return self.conn.execute(sql, args).fetchall()

    def iter_rows(self, columns: list[str] | None = None, batch: int = 5000) -> Iterator[list[tuple]]:
        cols = columns or COLUMN_NAMES
        cur = self.conn.execute(f"SELECT {', '.join(cols)} FROM trials ORDER BY config, trial")
        while True:
            rows = cur.fetchmany(batch)
            if not rows:
                return
            yield rows


def make_row(record: dict[str, Any], *, sc_hash: str, sweep_hash: str) -> dict[str, Any]:
    """Flatten a worker record (with its summary dict) into a store row."""
    s = record.get("summary") or {}
    timing = s.get("timing") or {}
    versions = s.get("versions") or {}
    cfg = s.get("config") or {}
    max_time = record.get("max_time_s")
    if max_time is None:
        max_time = (cfg.get("sim") or {}).get("max_time_s")
    captured = s.get("captured")
    return {
        "config": record["config"], "trial": int(record["trial"]),
        "master_seed": record.get("master_seed"), "world_seed": record.get("world_seed"),
        "agent_seed": record.get("agent_seed"), "status": record["status"],
        "captured": None if captured is None else int(bool(captured)),
        "acquisition_time_s": _num(s.get("acquisition_time_s")),
        "localized_time_s": _num(s.get("localized_time_s")), "sim_time_s": _num(s.get("sim_time_s")),
        "max_time_s": _num(max_time), "steps": s.get("steps"),
        "wall_time_s": _num(timing.get("wall_time_s", record.get("wall_time_s"))),
        "real_time_factor": _num(timing.get("real_time_factor")),
        "error": record.get("error"), "code_version": versions.get("cosim", record.get("code_version")),
        "scenario_hash": sc_hash, "sweep_hash": sweep_hash, "worker": record.get("worker"),
        "attempts": record.get("attempts", 1), "finished_at": time.time(),
        "summary_json": json.dumps(s, sort_keys=True, default=str) if s else None,
    }


@dataclass
class Outcomes:
    """What the report needs, as arrays (one entry per stored row, grouped by configuration)."""

    configs: list[dict[str, Any]]  # the configs table in sweep order (may be empty for foreign DBs)
    names: list[str]  # configuration names in report order
    config: np.ndarray  # int index into ``names`` per row
    status: np.ndarray  # str per row
    time_s: np.ndarray  # acquisition time, NaN when not captured
    max_time_s: np.ndarray  # the trial's time limit
    sim_time_s: np.ndarray
    meta: dict[str, str]
    trial: np.ndarray = None  # int trial index per row (trial k of every configuration faces the same target)
    master_seed: np.ndarray = None  # per row (-1 where not stored)


def read_outcomes(path: str | os.PathLike) -> Outcomes:
    """Load the columns the report uses from a store (fast: one query, no JSON parsing)."""
    store = ResultsStore(path, create=False)
    try:
        meta = store.meta()
        configs = store.configs()
        rows = store.outcome_rows()
    except sqlite3.DatabaseError as exc:
        raise UserError(f"not a cosim results store ({exc})", file=str(path)) from None
    finally:
        store.close()
    known = [c["name"] for c in configs]
    present = {r[0] for r in rows}
    names = [n for n in known if n in present] + sorted(present - set(known))
    index = {n: i for i, n in enumerate(names)}
    cfg = np.fromiter((index[r[0]] for r in rows), dtype=np.int64, count=len(rows))
    status = np.array([r[1] for r in rows], dtype=object)
    captured = np.array([bool(r[2]) if r[2] is not None else False for r in rows], dtype=bool)
    t = np.array([np.nan if r[3] is None else r[3] for r in rows], dtype=float)
    t[~captured] = np.nan
    mx = np.array([np.nan if r[4] is None else r[4] for r in rows], dtype=float)
    st = np.array([np.nan if r[5] is None else r[5] for r in rows], dtype=float)
    trial = np.array([-1 if r[6] is None else r[6] for r in rows], dtype=np.int64)
    master = np.array([-1 if r[7] is None else r[7] for r in rows], dtype=np.int64)
    return Outcomes(configs=[c for c in configs if c["name"] in present], names=names, config=cfg,
                    status=status, time_s=t, max_time_s=mx, sim_time_s=st, meta=meta, trial=trial, master_seed=master)


def export(store: ResultsStore, out: str | os.PathLike) -> int:
    """Write every row to ``out`` (.csv or .parquet), streaming in batches; returns the row count."""
    from cosim.common.atomic import temp_path

    out = Path(out)
    suffix = out.suffix.lower()
    n = 0
    if suffix == ".csv":
        import csv

        with temp_path(out, key="--export") as tmp:
            with open(tmp, "w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh)
                w.writerow(COLUMN_NAMES)
                for rows in store.iter_rows():
                    w.writerows(rows)
                    n += len(rows)
    elif suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise UserError("parquet export needs pyarrow (pip install pyarrow); or use .csv",
                            key="--export") from None
        types = {"INTEGER": pa.int64(), "REAL": pa.float64(), "TEXT": pa.string()}
        schema = pa.schema([(c, types[t.split()[0]]) for c, t in _COLUMNS])
        with temp_path(out, key="--export") as tmp:
            with pq.ParquetWriter(str(tmp), schema) as writer:
                for rows in store.iter_rows():
                    cols = list(zip(*rows))
                    writer.write_table(pa.table({c: pa.array(v, type=schema.field(c).type)
                                                 for c, v in zip(COLUMN_NAMES, cols)}, schema=schema))
                    n += len(rows)
    else:
        raise UserError("export file must end in .csv or .parquet", file=str(out), key="--export")
    return n
