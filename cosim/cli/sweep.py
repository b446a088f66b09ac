"""``cosim sweep``: run (or resume) a sweep into its results store, ``--show`` a row's command, ``--export``.

The sweep file and seeds are :mod:`cosim.study.sweep`, the executors :mod:`cosim.study.executors`, the
store :mod:`cosim.study.store`; this module ties them together for the command line.
"""

from __future__ import annotations

import collections
import json
import os
import sys
from pathlib import Path
from typing import Any

from cosim import __version__
from cosim.common.errors import UserError
from cosim.study.executors import run_dask, run_local
from cosim.study.store import ResultsStore, export, make_row
from cosim.study.sweep import Sweep, agent_seed, load_sweep, scenario_hash, show_command, world_seed
from cosim.study.trial import observer_class

#: Status values; "interrupted" records are never stored (the trial did not finish).
FINISHED_STATUSES = ("captured", "censored", "failed", "timeout")


def _config_rows(sw: Sweep) -> list[dict[str, Any]]:
    rows = []
    for i, c in enumerate(sw.configs):
        sc = sw.scenario(c.name)
        rows.append({"name": c.name, "position": i, "agents": sc.agents.count, "planner": sc.planner.kind,
                     "horizon_edges": sc.planner.horizon_edges, "comm_radius_frac": sc.comms.radius_frac,
                     "comm_radius_m": sc.comms.radius_m, "camera_rate_hz": sc.camera.rate_hz,
                     "max_time_s": sc.sim.max_time_s, "overrides_json": json.dumps(list(map(list, c.overrides))),
                     "scenario_json": json.dumps(sc.to_dict(), sort_keys=True)})
    return rows


def _check_store(store: ResultsStore, sw: Sweep, force: bool) -> None:
    meta = store.meta()
    old = meta.get("sweep_hash")
    if old and old != sw.file_hash and not force:
        what = (f"sweep {meta.get('sweep_name')!r} ({meta.get('sweep_file')})" if meta.get("sweep_name") != sw.name
                else f"another version of the sweep file {meta.get('sweep_file')} (its content changed)")
        raise UserError(f"this results store was made by {what}; use another --db, or --force to add to it "
                        "(rows whose scenario or seeds differ are then re-run)", file=str(store.path), key="--db")


def main_sweep(args) -> int:
    """``cosim sweep``: run (or resume) a sweep, ``--show`` a row's command, or ``--export`` the store."""
    quiet = bool(getattr(args, "quiet", False))
    force = bool(getattr(args, "force", False))
    sw = load_sweep(args.sweep, getattr(args, "overrides", None) or ()) if getattr(args, "sweep", None) else None

    if getattr(args, "show", None):
        if sw is None:
            raise UserError("needs the sweep file: cosim sweep SWEEP.toml --show CONFIG K", key="--show")
        name, k = args.show
        try:
            k = int(k)
        except ValueError:
            raise UserError(f"K must be a trial index, got {k!r}", key="--show") from None
        print(show_command(sw, name, k))
        if getattr(args, "db", None) and Path(args.db).exists():
            with ResultsStore(args.db, create=False) as store:
                row = store.row_seeds(name, k)
            if row and (row[0], row[1]) != (world_seed(sw.seed, k), agent_seed(sw.seed, k, name)):
                print(f"note: the stored row has seeds {row[0]}/{row[1]} (another sweep version)", file=sys.stderr)
            elif row and not quiet:
                print(f"# stored row: status {row[2]}", file=sys.stderr)
        return 0

    if not getattr(args, "db", None):
        raise UserError("required: the SQLite results store to run into (cosim sweep SWEEP.toml --db DB)", key="--db")

    if getattr(args, "export", None):
        with ResultsStore(args.db, create=False) as store:
            if sw is not None:
                _check_store(store, sw, force)
            n = export(store, args.export)
        if not quiet:
            print(f"exported {n} rows to {args.export}", file=sys.stderr)
        return 0

    if sw is None:
        raise UserError("give the sweep file: cosim sweep SWEEP.toml --db DB", key="SWEEP.toml")
    workers = args.workers if getattr(args, "workers", None) is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise UserError(f"must be at least 1, got {workers}", key="--workers")
    timeout = getattr(args, "trial_timeout", None)
    if timeout is not None and timeout <= 0:
        raise UserError(f"must be positive, got {timeout:g}", key="--trial-timeout")
    observers = tuple(getattr(args, "observer", None) or ())
    observers_dir = str(sw.path.resolve().parent)
    for spec in observers:  # imported here first: a bad one is exit 2 before any trial (workers build them)
        observer_class(spec, base_dir=observers_dir)

    with ResultsStore(args.db) as store:
        _check_store(store, sw, force)
        hashes = {c.name: scenario_hash(sw.scenario(c.name)) for c in sw.configs}
        done = store.done()
        stale = [key for key, (w, a, h) in done.items() if key[0] in hashes and key[1] < sw.trials and
                 (w, a, h) != (world_seed(sw.seed, key[1]), agent_seed(sw.seed, key[1], key[0]), hashes[key[0]])]
        if stale and not force:
            raise UserError(f"{len(stale)} stored rows were made with another scenario or seeds (base scenario "
                            f"edited?), e.g. {stale[0][0]} #{stale[0][1]}; use --force to re-run them",
                            file=str(store.path), key="--db")
        store.set_meta({"schema_version": ResultsStore.SCHEMA_VERSION, "sweep_name": sw.name, "sweep_file": str(sw.path.resolve()),
                        "sweep_hash": sw.file_hash, "master_seed": sw.seed, "trials": sw.trials,
                        "configs": json.dumps([c.name for c in sw.configs]), "code_version": __version__,
                        "base": str(sw.base) if sw.base else ""})
        store.put_configs(_config_rows(sw))
        stale_set = set(stale)
        todo = [(c.name, k) for k in range(sw.trials) for c in sw.configs
                if (c.name, k) not in done or (c.name, k) in stale_set]
        total = sw.tasks()
        already = total - len(todo)
        del done
        if todo:  # warm the network cache once here, so workers do not race to generate it
            from cosim.world.cache import scenario_network

            for c in sw.configs:
                try:
                    scenario_network(sw.scenario(c.name))
                except UserError:
                    pass  # reported per trial by the worker

        def gen():
            for name, k in todo:
                yield {"config": name, "trial": k, "master_seed": sw.seed, "world_seed": world_seed(sw.seed, k),
                       "agent_seed": agent_seed(sw.seed, k, name), "scenario": sw.scenario(name),
                       "trial_timeout_s": timeout, "observers": observers, "observers_dir": observers_dir}

        from tqdm import tqdm

        counts = collections.Counter()
        bar = tqdm(total=total, initial=already, unit="trial", disable=quiet, dynamic_ncols=True,
                   desc=sw.name, file=sys.stderr, smoothing=0.1)

        def on_record(rec: dict[str, Any]) -> None:
            if rec.get("status") not in FINISHED_STATUSES:  # interrupted: not finished, run it next time
                counts["interrupted"] += 1
                return
            store.put(make_row(rec, sc_hash=hashes[rec["config"]], sweep_hash=sw.file_hash))
            counts[rec["status"]] += 1
            bar.update(1)
            bar.set_postfix(failed=counts["failed"], timeout=counts["timeout"], captured=counts["captured"],
                            refresh=False)

        try:
            if getattr(args, "scheduler", None):
                run_dask(gen(), on_record, address=args.scheduler)
            else:
                run_local(gen(), on_record, workers=min(workers, max(1, len(todo))))
        finally:
            bar.close()
        n_failed = store.count(status="failed")
    if not quiet:
        ran = sum(counts.values())
        print(f"{sw.name}: ran {ran} trials ({already} already stored): {counts['captured']} captured, "
              f"{counts['censored']} censored, {counts['timeout']} timed out, {counts['failed']} failed; "
              f"store {args.db}", file=sys.stderr)
    if n_failed:
        print(f"cosim: {n_failed} trials in the store failed; see the error column "
              f"(sqlite3 {args.db} \"SELECT config, trial, error FROM trials WHERE status='failed'\")",
              file=sys.stderr)
        return 1
    return 0
