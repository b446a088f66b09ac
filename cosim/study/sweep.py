"""Monte Carlo sweeps: a sweep file, common-random-number seeds, worker processes, a resumable store.

A sweep file (``sweeps/*.toml``) names a base scenario, a set of configurations (override sets, e.g.
the paper's ``A4D20P3`` or ``A2Rand``), the number of trials per configuration and a master seed. See
``docs/sweeps.md`` for the format.

Seeds (common random numbers)
    The world of trial ``k`` (target start and turns, background traffic, SUMO) comes from
    ``world_seed(master, k) = SeedSequence([master, k]).generate_state(1)[0]`` only, so every
    configuration faces the same target paths. The agents' streams come from
    ``agent_seed(master, k, name) = SeedSequence([master, k, config_key(name)]).generate_state(1)[0]``
    where ``config_key`` is the first 8 bytes (little endian) of ``sha256(name)``. Both are plain ints
    that ``cosim run --seed S --agent-seed A`` accepts, so any row can be re-run alone
    (``cosim sweep SWEEP --show CONFIG K``).

Execution
    Trials run in worker processes (``ProcessPoolExecutor``, "spawn" context, one per core by default),
    or on a Dask cluster with ``--scheduler``. Each worker process keeps one :class:`cosim.sim.TrialRunner`
    in the module variable ``_RUNNER`` so SUMO start-up and network loading are paid once per worker.
    Only the client writes the store; workers return plain record dicts.

Store
    SQLite in WAL mode, one row per (config, trial), each row committed as its trial finishes; a rerun
    skips stored rows. This is the only module that touches SQLite (:mod:`cosim.stats` reads through
    :func:`read_outcomes`).
"""

from __future__ import annotations

import atexit
import collections
import hashlib
import itertools
import json
import math
import os
import re
import shlex
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from cosim import __version__
from cosim.common.errors import UserError
from cosim.config.scenario import Scenario, build_scenario, parse_override, read_toml
from cosim.study.store import ResultsStore, export, make_row

#: Status values; "interrupted" records are never stored (the trial did not finish).
FINISHED_STATUSES = ("captured", "censored", "failed", "timeout")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_TOP_KEYS = ("name", "description", "base", "trials", "seed", "set", "grid", "configs")


# ====================================================================== seeds
def config_key(name: str) -> int:
    """A stable 64-bit integer for a configuration name: the first 8 bytes of sha256, little endian.

    Never Python's ``hash()``, which is salted per process.
    """
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


def world_seed(master: int, k: int) -> int:
    """Seed of the world of trial ``k`` (target, traffic, SUMO): depends on (master, k) only."""
    return int(np.random.SeedSequence([int(master), int(k)]).generate_state(1)[0])


def agent_seed(master: int, k: int, name: str) -> int:
    """Seed of the agents' streams (cameras, filters, planners) of trial ``k`` of configuration ``name``."""
    return int(np.random.SeedSequence([int(master), int(k), config_key(name)]).generate_state(1)[0])


# ====================================================================== sweep file
@dataclass(frozen=True)
class ConfigSpec:
    """One named configuration: the overrides applied to the base scenario, in order."""

    name: str
    overrides: tuple[tuple[str, Any], ...]  # the sweep's [set] first, then the configuration's own
    origin: str  # "grid" or "configs"


@dataclass
class Sweep:
    path: Path
    name: str
    description: str
    base: Path | None  # absolute path of the base scenario, None = built-in defaults
    trials: int
    seed: int
    configs: list[ConfigSpec]
    file_hash: str  # sha256 of the sweep file's bytes
    _base_data: dict = field(default_factory=dict, repr=False)
    _scenarios: dict = field(default_factory=dict, repr=False)

    def config(self, name: str) -> ConfigSpec:
        for c in self.configs:
            if c.name == name:
                return c
        raise UserError(f"no configuration {name!r} (have: {', '.join(c.name for c in self.configs)})",
                        file=str(self.path), key="configs")

    def scenario(self, name: str) -> Scenario:
        """The validated scenario of configuration ``name`` (built once)."""
        if name not in self._scenarios:
            self._scenarios[name] = self._build(self.config(name))
        return self._scenarios[name]

    def _build(self, spec: ConfigSpec) -> Scenario:
        if self.base is not None:
            source, base_dir = str(self.base), str(self.base.parent)
        else:  # no base: relative paths in overrides are relative to the sweep file
            source, base_dir = None, str(self.path.resolve().parent)
        try:
            return build_scenario(self._base_data, list(spec.overrides), source=source, base_dir=base_dir)
        except UserError as exc:
            table = "grid" if spec.origin == "grid" else f"configs.{spec.name}"
            keys = [k for k, _ in spec.overrides]
            if exc.key in keys:
                key = f"{table}.{exc.key}" if spec.origin == "configs" else f"grid.{exc.key}"
                raise UserError(f"{exc.message} (configuration {spec.name})", file=str(self.path),
                                key=key) from None
            raise UserError(f"{exc} (configuration {spec.name})", file=str(self.path), key=table) from None

    def tasks(self) -> int:
        return self.trials * len(self.configs)


def _flatten(table: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """``{"agents": {"count": 2}, "planner.kind": "mi"}`` -> ``[("agents.count", 2), ("planner.kind", "mi")]``."""
    out = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(_flatten(v, key + "."))
        else:
            out.append((key, v))
    return out


def _grid_part(key: str, value: Any) -> str:
    """Name fragment of one grid value: ``A4``, ``D20``, ``P3`` as in the paper's Fig. 8."""
    if key == "agents.count":
        return f"A{value}"
    if key == "comms.radius_frac":
        return f"D{round(100 * float(value))}"
    if key == "planner.horizon_edges":
        return f"P{value}"
    if key == "comms.radius_m":
        return f"C{float(value):g}"
    if key == "planner.kind":
        return {"random": "Rand", "random_goal": "RandGoal", "mi": "MI"}.get(str(value), str(value))
    short = key.split(".")[-1]
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return f"_{short}{re.sub(r'[^A-Za-z0-9.+-]', '', text)}"


def load_sweep(path: str | os.PathLike, overrides: Iterable[str] = ()) -> Sweep:
    """Read and validate a sweep file; every configuration's scenario is built (and so validated).

    ``overrides`` (``"key=value"``, as ``cosim sweep --set``) apply to every configuration after the
    file's ``[set]``; they are part of the sweep's identity (its hash), so a store made without them
    is not mixed with one made with them.
    """
    overrides = tuple(overrides)
    extra_ov = tuple(parse_override(o) for o in overrides)
    p = Path(path)
    file = str(p)
    data, raw = read_toml(p, what="sweep file")
    for k in data:
        if k not in _TOP_KEYS:
            raise UserError(f"unknown key (known: {', '.join(_TOP_KEYS)})", file=file, key=k)

    def need(key, kind, default=None):
        v = data.get(key, default)
        if v is None:
            raise UserError("must be set", file=file, key=key)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise UserError(f"must be {kind.__name__}, got {type(v).__name__} {v!r}", file=file, key=key)
        return v

    name = need("name", str, p.stem)
    description = need("description", str, "")
    trials = need("trials", int)
    if trials < 1:
        raise UserError(f"must be at least 1, got {trials}", file=file, key="trials")
    seed = need("seed", int)
    if seed < 0:
        raise UserError(f"must be >= 0 (a SeedSequence entropy), got {seed}", file=file, key="seed")

    base = None
    base_data: dict = {}
    if "base" in data:
        base_text = need("base", str)
        base = Path(base_text)
        if not base.is_absolute():
            base = p.resolve().parent / base
        base = Path(os.path.normpath(base))
        if not base.exists():
            raise UserError(f"base scenario does not exist: {base}", file=file, key="base")
        base_data, _ = read_toml(base, what="base scenario")

    common = data.get("set", {})
    if not isinstance(common, dict):
        raise UserError("must be a table of overrides applied to every configuration", file=file, key="set")
    common_ov = tuple(_flatten(common)) + extra_ov

    configs: list[ConfigSpec] = []
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise UserError("must be a table of key = [values]", file=file, key="grid")
    grid_items = _flatten(grid)
    for key, values in grid_items:
        if not isinstance(values, list) or not values:
            raise UserError("must be a non-empty list of values", file=file, key=f"grid.{key}")
    if grid_items:
        keys = [k for k, _ in grid_items]
        for combo in itertools.product(*(v for _, v in grid_items)):
            cname = "".join(_grid_part(k, v) for k, v in zip(keys, combo)).lstrip("_")
            configs.append(ConfigSpec(cname, common_ov + tuple(zip(keys, combo)), "grid"))
    explicit = data.get("configs", {})
    if not isinstance(explicit, dict):
        raise UserError("must be a table of [configs.NAME] tables", file=file, key="configs")
    for cname, table in explicit.items():
        if not isinstance(table, dict):
            raise UserError("must be a table of overrides", file=file, key=f"configs.{cname}")
        configs.append(ConfigSpec(cname, common_ov + tuple(_flatten(table)), "configs"))
    if not configs:
        raise UserError("no configurations: add a [grid] or [configs.NAME] tables", file=file)
    seen: set[str] = set()
    for c in configs:
        if not _NAME_RE.match(c.name):
            raise UserError(f"configuration name {c.name!r} must be letters, digits, '_', '.', '+', '-'",
                            file=file, key=f"configs.{c.name}")
        if c.name in seen:
            raise UserError(f"configuration {c.name!r} is defined twice (the grid names its "
                            "configurations A{{n}}D{{pct}}P{{p}}; rename the explicit one)",
                            file=file, key=f"configs.{c.name}")
        seen.add(c.name)

    sw = Sweep(path=p, name=name, description=description, base=base, trials=trials, seed=seed,
               configs=configs, file_hash=hashlib.sha256(raw + "".join(f"\n--set {o}" for o in overrides)
                                                         .encode()).hexdigest(), _base_data=base_data)
    if base is not None:
        try:
            build_scenario(base_data, [], source=str(base), base_dir=str(base.parent))
        except UserError as exc:
            if exc.file is None:
                exc.file = str(base)
            raise
    for c in configs:
        sw.scenario(c.name)
    return sw


# ====================================================================== reproduction
def toml_value(v: Any) -> str:
    """A TOML literal that :func:`cosim.scenario.parse_override` reads back as ``v``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return {math.inf: "inf", -math.inf: "-inf"}.get(v, "nan")
        return repr(v)
    if isinstance(v, str):  # a TOML basic string: escape quotes, backslashes and control characters
        body = "".join(f"\\u{ord(ch):04x}" if ord(ch) < 0x20 or ord(ch) == 0x7F
                       else "\\" + ch if ch in '"\\' else ch for ch in v)
        return f'"{body}"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def run_argv(sw: Sweep, name: str, k: int) -> tuple[str | None, list[str]]:
    """``(folder to run in or None, argv)`` of the ``cosim run`` that reproduces row (name, k) exactly.

    The base scenario is given by its absolute path (the summary records the path it was loaded from).
    Without a base, a relative ``network.file`` is relative to the sweep file, so the command must run
    in the sweep file's folder.
    """
    spec = sw.config(name)
    if not 0 <= k < sw.trials:
        raise UserError(f"trial index must be in 0..{sw.trials - 1}, got {k}", file=str(sw.path), key="trials")
    argv = ["cosim", "run"]
    run_dir = None
    if sw.base is not None:
        argv.append(str(sw.base))
    elif any(key == "network.file" and isinstance(v, str) and not Path(v).is_absolute()
             for key, v in spec.overrides):
        run_dir = str(sw.path.resolve().parent)
    for key, v in spec.overrides:
        argv += ["--set", f"{key}={toml_value(v)}"]
    argv += ["--seed", str(world_seed(sw.seed, k)), "--agent-seed", str(agent_seed(sw.seed, k, name))]
    return run_dir, argv


def show_command(sw: Sweep, name: str, k: int) -> str:
    run_dir, argv = run_argv(sw, name, k)
    cmd = shlex.join(argv)
    return f"cd {shlex.quote(run_dir)} && {cmd}" if run_dir else cmd


def scenario_hash(sc: Scenario) -> str:
    return hashlib.sha256(json.dumps(sc.to_dict(), sort_keys=True).encode()).hexdigest()



# ====================================================================== workers
_RUNNER = None  # this worker process's TrialRunner (created on first use, kept for the process's life)
_RUNNER_LOCK = threading.Lock()  # libsumo is not thread-safe: one trial at a time per process


def _close_runner() -> None:
    global _RUNNER
    if _RUNNER is not None:
        _RUNNER.close()
        _RUNNER = None


def _worker_init(parent_pid: int) -> None:
    """Initialiser of local worker processes: ignore Ctrl-C (the client handles it) and exit if orphaned."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:  # the client died (even kill -9): do not run on alone
                os._exit(3)

    threading.Thread(target=watch, name="cosim-orphan-watch", daemon=True).start()


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one trial in this process with the process's :class:`TrialRunner`; never raises.

    ``task`` holds config, trial, master_seed, world_seed, agent_seed, scenario (a Scenario), and
    trial_timeout_s. Returns a record: the task's identity plus status, summary (dict or None), error.
    """
    global _RUNNER
    record = {k: task[k] for k in ("config", "trial", "master_seed", "world_seed", "agent_seed")}
    record["max_time_s"] = float(task["scenario"].sim.max_time_s)
    record["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    record["attempts"] = task.get("attempts", 1)
    t0 = time.perf_counter()
    with _RUNNER_LOCK:
        try:
            if _RUNNER is None:
                from cosim.engine import Runner

                _RUNNER = Runner()
                atexit.register(_close_runner)  # closes SUMO and removes its temporary files
            summary = _RUNNER.run(task["scenario"], seed=task["world_seed"], agent_seed=task["agent_seed"],
                                  trial_timeout_s=task.get("trial_timeout_s"))
            record["summary"] = summary
            record["status"] = str(summary.get("status", "failed"))
            record["error"] = summary.get("error")
        except BaseException as exc:  # noqa: BLE001 - a trial that raises is data, not a crash
            if isinstance(exc, KeyboardInterrupt):
                record["status"] = "interrupted"
            else:
                record["status"] = "failed"
            tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
            record["error"] = f"{type(exc).__name__}: {exc}\n" + "".join(tb[-6:])
            record["summary"] = None
            record["wall_time_s"] = time.perf_counter() - t0
            # the runner may be in a bad state (half-started SUMO): start afresh next time
            runner, _RUNNER = _RUNNER, None
            if runner is not None:
                try:
                    runner.close()
                except Exception:  # noqa: BLE001
                    pass
    return record


# ====================================================================== execution
@dataclass
class _Task:
    spec: dict[str, Any]
    attempts: int = 0


def _failed_record(task: dict[str, Any], error: str, attempts: int) -> dict[str, Any]:
    rec = {k: task[k] for k in ("config", "trial", "master_seed", "world_seed", "agent_seed")}
    rec.update(status="failed", summary=None, error=error, attempts=attempts, worker=None,
               max_time_s=float(task["scenario"].sim.max_time_s))
    return rec


def _kill_pool(pool) -> None:
    """Stop a ProcessPoolExecutor now: cancel queued trials and kill its worker processes."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        try:
            p.kill()
        except Exception:  # noqa: BLE001
            pass
    for p in procs:
        try:
            p.join(5)
        except Exception:  # noqa: BLE001
            pass


def _take(tasks: Iterator[dict[str, Any]], n: int) -> tuple[list[dict[str, Any]], bool]:
    """Up to ``n`` more trials from the lazy task iterator, and whether it is now exhausted.

    Both executors pull through this, so at most their in-flight limit of trials is ever in memory.
    """
    n = max(0, n)
    batch = list(itertools.islice(tasks, n))
    return batch, len(batch) < n


def run_local(tasks: Iterator[dict[str, Any]], on_record, *, workers: int, fn=None) -> None:
    """Run ``tasks`` in a pool of ``workers`` spawned processes, calling ``on_record`` for each result.

    At most ``2 * workers`` trials are submitted at a time. When a worker process dies
    (``BrokenProcessPool``), the pool is replaced and the trials that were in flight are retried one at
    a time (so the culprit is known); a trial that kills its worker again, alone, is recorded as failed.
    ``fn`` is the picklable task function (default :func:`run_task`).
    """
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    fn = fn or run_task

    def new_pool():
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                   initargs=(os.getpid(),))

    pool = new_pool()
    in_flight: dict[Any, _Task] = {}
    suspects: collections.deque[_Task] = collections.deque()
    tasks = iter(tasks)
    exhausted = False
    limit = 2 * workers
    try:
        while True:
            if suspects:
                if not in_flight:  # a suspect runs alone, so a second crash is its own
                    t = suspects.popleft()
                    t.attempts += 1
                    in_flight[pool.submit(fn, dict(t.spec, attempts=t.attempts))] = t
            else:
                if not exhausted:
                    new, exhausted = _take(tasks, limit - len(in_flight))
                    for spec in new:
                        in_flight[pool.submit(fn, dict(spec, attempts=1))] = _Task(spec, attempts=1)
            if not in_flight:
                if exhausted and not suspects:
                    break
                continue
            done, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            broken = False
            alone = len(in_flight) == 1
            for f in done:
                t = in_flight.pop(f)
                try:
                    rec = f.result()
                except BrokenProcessPool as exc:
                    broken = True
                    if alone and t.attempts >= 2:
                        on_record(_failed_record(t.spec, f"worker process died twice running this trial "
                                                         f"({exc})", t.attempts))
                    else:
                        suspects.append(t)
                    continue
                on_record(rec)
            if broken:
                # every other future of a broken pool fails too: collect them, then start a new pool
                for f in list(in_flight):
                    t = in_flight.pop(f)
                    try:
                        on_record(f.result())
                    except BrokenProcessPool:
                        suspects.append(t)
                _kill_pool(pool)
                pool = new_pool()
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown(wait=True)


def _dask_run(task: dict[str, Any]) -> dict[str, Any]:
    """The Dask task: :func:`run_task` in the worker process (its TrialRunner kept across tasks)."""
    return run_task(task)


def run_dask(tasks: Iterator[dict[str, Any]], on_record, *, address: str) -> None:
    """Run ``tasks`` on the Dask cluster at ``address``; about ``2 x`` its threads are in flight.

    Start workers with one thread each (``dask worker ADDR --nthreads 1 --nworkers N``): libsumo runs
    one simulation per process, so a worker process runs one trial at a time anyway (a lock).
    A worker that dies is handled by the scheduler (it reschedules the task, up to its
    ``allowed-failures``); a trial that ends in ``KilledWorker`` is recorded as failed.
    """
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask distributed (pip install distributed)", key="--scheduler") from None
    try:
        client = Client(address, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise UserError(f"cannot connect to the Dask scheduler {address}: {exc}", key="--scheduler") from None
    try:
        def capacity() -> int:
            try:
                return max(2, 2 * sum(client.nthreads().values()))
            except Exception:  # noqa: BLE001
                return 2

        ac = as_completed(loop=client.loop)
        owner: dict[Any, dict[str, Any]] = {}
        tasks = iter(tasks)
        exhausted = False

        def refill():
            nonlocal exhausted
            if exhausted:
                return
            new, exhausted = _take(tasks, capacity() - len(owner))
            for spec in new:
                fut = client.submit(_dask_run, spec, pure=False,
                                    key=f"cosim-trial-{spec['config']}-{spec['trial']}-{os.urandom(4).hex()}")
                owner[fut] = spec
                ac.add(fut)

        refill()
        while owner:
            fut = next(ac)
            spec = owner.pop(fut)
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker or a lost connection
                rec = _failed_record(spec, f"{type(exc).__name__}: {exc}", 1)
            fut.release()
            on_record(rec)
            refill()
    finally:
        client.close()


# ====================================================================== main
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
            raise UserError("--show needs the sweep file", key="--show")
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
        raise UserError("--db is required (the SQLite results store)", key="--db")

    if getattr(args, "export", None):
        with ResultsStore(args.db, create=False) as store:
            if sw is not None:
                _check_store(store, sw, force)
            n = export(store, args.export)
        if not quiet:
            print(f"exported {n} rows to {args.export}", file=sys.stderr)
        return 0

    if sw is None:
        raise UserError("give the sweep file: cosim sweep SWEEP.toml --db DB")
    workers = args.workers if getattr(args, "workers", None) is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise UserError(f"must be at least 1, got {workers}", key="--workers")
    timeout = getattr(args, "trial_timeout", None)
    if timeout is not None and timeout <= 0:
        raise UserError(f"must be positive, got {timeout:g}", key="--trial-timeout")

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
                       "trial_timeout_s": timeout}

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
