"""Executors of a sweep's trials: local worker processes or a Dask cluster.

Trials run in worker processes (``ProcessPoolExecutor``, "spawn" context, one per core by default,
:func:`run_local`), or on a Dask cluster (:func:`run_dask`, ``cosim sweep --scheduler``). Each worker
process keeps one :class:`cosim.engine.Runner` in the module variable ``_RUNNER`` so SUMO start-up and
network loading are paid once per worker. Workers return plain record dicts (:func:`run_task`); only
the client writes the store. The functions a worker runs (:func:`run_task`, :func:`_worker_init`,
:func:`_dask_run`) live at module level here, so a spawned process or a Dask worker can import them.

Plug-ins (``"module:attr"`` planners, fusion rules and observers). The client sends each trial's scenario
pickled (:class:`PackedScenario`) with its plug-in specs and its folder. A worker first imports every plug-in
the way ``cosim run`` does (:func:`cosim.common.registry.load_attr`: the scenario's folder, the current folder,
``sys.path``), and only then unpickles the scenario, which may hold an instance of a plug-in's ``Settings``
class (unpickling it needs the plug-in's module: a spawned worker that unpickled it first died with
``ModuleNotFoundError`` before it could say so). Local workers run in the client's folder with its
``sys.path``, so they find what the client found. A Dask worker may run on another machine: the client sends it
the plug-in modules that cosim found in the scenario's or the current folder (:func:`_upload_plugins`, Dask's
``UploadFile`` worker plug-in: workers that join later get them too); modules found on ``sys.path`` (installed,
or on ``PYTHONPATH``), and what a plug-in imports, must be importable on the workers as they are here. A worker
that cannot import a plug-in returns a ``fatal`` record and the executor stops the sweep with one line naming
the module and the fix (a :class:`~cosim.common.errors.UserError`); no row is stored for it.
"""

from __future__ import annotations

import atexit
import collections
import itertools
import os
import signal
import socket
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Iterator

from cosim.common.errors import UserError
from cosim.common.registry import PluginImportError, PluginSource, load_attr, plugin_sources


# ====================================================================== what a worker is sent
@dataclass(frozen=True)
class PackedScenario:
    """A trial's scenario as the client sends it to a worker: pickled, with what the worker must import first.

    ``plugins``: ``(key, kind, spec)`` of each ``"module:attr"`` plug-in of the scenario (``planner.kind``,
    ``comms.fusion``); ``base_dir``: the scenario's folder, where the client looked for them first; ``sources``:
    the plug-in modules that cosim found in its own folders (the scenario's, the current one), for Dask workers.
    """

    data: bytes
    base_dir: str | None
    plugins: tuple[tuple[str, str, str], ...]
    sources: tuple[PluginSource, ...]
    name: str
    max_time_s: float


def scenario_plugins(sc) -> tuple[tuple[str, str, str], ...]:
    """``(key, kind, spec)`` of the ``"module:attr"`` plug-ins a scenario names."""
    out = []
    for key, kind, spec in (("planner.kind", "planner", sc.planner.kind), ("comms.fusion", "fusion rule",
                                                                           sc.comms.fusion)):
        if isinstance(spec, str) and ":" in spec:
            out.append((key, kind, spec))
    return tuple(out)


def pack_scenario(sc) -> PackedScenario:
    """``sc`` as a worker is sent it (see :class:`PackedScenario`)."""
    import pickle

    plugins = scenario_plugins(sc)
    return PackedScenario(data=pickle.dumps(sc, protocol=pickle.HIGHEST_PROTOCOL), base_dir=sc.base_dir,
                          plugins=plugins, sources=tuple(plugin_sources([p[2] for p in plugins], base_dir=sc.base_dir)),
                          name=sc.name, max_time_s=float(sc.sim.max_time_s))


class _Packer:
    """Packs each distinct Scenario object of a sweep once (a sweep builds one per configuration)."""

    def __init__(self) -> None:
        self._cache: dict[int, tuple[Any, PackedScenario]] = {}

    def __call__(self, task: dict[str, Any]) -> dict[str, Any]:
        sc = task.get("scenario")
        if sc is None or isinstance(sc, PackedScenario):
            return task
        hit = self._cache.get(id(sc))
        if hit is None or hit[0] is not sc:
            hit = self._cache[id(sc)] = (sc, pack_scenario(sc))  # keeps sc alive: its id is not reused
        return dict(task, scenario=hit[1])


def _max_time(task: dict[str, Any]) -> float:
    sc = task["scenario"]
    return float(sc.max_time_s if isinstance(sc, PackedScenario) else sc.sim.max_time_s)


def observer_sources(task: dict[str, Any]) -> list[PluginSource]:
    """The modules of a task's observers (``observers``: specs, ``observers_dir``: where the client looked first)
    that cosim found in its own folders."""
    return plugin_sources(task.get("observers") or (), base_dir=task.get("observers_dir"))


class WorkerImportError(Exception):
    """Raised in a worker that cannot import a plug-in (see :func:`run_task`): ``key`` the scenario key (or
    ``--observer``) that names it, ``message`` which module, where and why."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.message = message
        super().__init__(f"{key}: {message}")


def _import_plugins(task: dict[str, Any]):
    """The task's scenario, after its plug-ins were imported here as ``cosim run`` imports them, and its
    observers (built from their specs); :class:`WorkerImportError` when a plug-in cannot be imported."""
    import pickle

    sc = task["scenario"]
    specs = list(sc.plugins) if isinstance(sc, PackedScenario) else []
    specs += [("--observer", "observer", o) for o in task.get("observers") or ()]
    for key, kind, spec in specs:
        base = task.get("observers_dir") if key == "--observer" else sc.base_dir
        try:
            load_attr(spec, base_dir=base, key=key, what=kind)
        except PluginImportError as exc:
            raise WorkerImportError(key, _import_message(exc.module, spec, kind, exc.reason, exc.looked_in)) from None
    if isinstance(sc, PackedScenario):
        try:
            sc = pickle.loads(sc.data)
        except Exception as exc:  # noqa: BLE001 - a module the scenario's pickle needs (a plug-in's import)
            what = ", ".join(f"{k} = {s!r}" for k, _, s in specs if k != "--observer") or "none"
            raise WorkerImportError("scenario", _import_message(
                getattr(exc, "name", None) or "?", None, "scenario's",
                f"{type(exc).__name__}: {exc} (while reading the scenario; its plug-ins: {what})")) from None
    from cosim.study.trial import make_observers

    return sc, make_observers(task.get("observers") or (), base_dir=task.get("observers_dir"))


def _import_message(module: str, spec: str | None, kind: str, reason: str, looked_in: tuple[str, ...] = ()) -> str:
    """What a worker could not import, where and why (the executor adds the fix)."""
    what = f"the {kind} module {module!r} ({spec!r})" if spec else f"the {kind} module {module!r}"
    where = f" (looked in {', '.join([*looked_in, 'sys.path'])})" if spec else ""
    return f"a worker ({socket.gethostname()}:{os.getpid()}) cannot import {what}{where}: {reason}"


#: how a user makes a plug-in importable, per executor (the end of a sweep's one-line error)
FIX_LOCAL = ("the worker processes import plug-ins as cosim run does (the scenario's folder, the folder the sweep "
             "runs in, then sys.path): keep the module there, or install it (pip install -e) or put its folder on "
             "PYTHONPATH")
FIX_DASK = ("cosim sweep sends the plug-in modules it finds in the scenario's or the current folder to the Dask "
            "workers; anything else they import must be installed in the workers' Python environment (pip install "
            "it there, or start the workers with its folder on PYTHONPATH)")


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
    if not os.environ.get("COSIM_THREADS"):  # the workers fill the cores already: one thread each
        os.environ["COSIM_THREADS"] = "1"

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:  # the client died (even kill -9): do not run on alone
                os._exit(3)

    threading.Thread(target=watch, name="cosim-orphan-watch", daemon=True).start()


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one trial in this process with the process's :class:`TrialRunner`; never raises.

    ``task`` holds config, trial, master_seed, world_seed, agent_seed, scenario (a :class:`PackedScenario` or a
    Scenario), trial_timeout_s, and optionally observers (``"module:attr"`` specs of Observer classes, built for
    each trial) with observers_dir (where to look for them first). Returns a record: the task's identity plus
    status, summary (dict or None), error; or, when this worker cannot import a plug-in, the identity and
    ``fatal`` (what it could not import): the executor then stops the sweep.
    """
    global _RUNNER
    record = {k: task[k] for k in ("config", "trial", "master_seed", "world_seed", "agent_seed")}
    record["max_time_s"] = _max_time(task)
    record["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    record["attempts"] = task.get("attempts", 1)
    t0 = time.perf_counter()
    with _RUNNER_LOCK:
        try:
            try:
                scenario, observers = _import_plugins(task)
            except WorkerImportError as exc:
                return dict(record, fatal=exc.message, fatal_key=exc.key)
            if _RUNNER is None:
                from cosim.engine import Runner

                _RUNNER = Runner()
                atexit.register(_close_runner)  # closes SUMO and removes its temporary files
            summary = _RUNNER.run(scenario, seed=task["world_seed"], agent_seed=task["agent_seed"],
                                  observers=observers, trial_timeout_s=task.get("trial_timeout_s"))
            record["summary"] = summary
            record["status"] = str(summary.get("status", "failed"))
            record["error"] = summary.get("error")
        except PluginImportError as exc:  # a plug-in the trial imports on its own (the engine's resolution)
            return dict(record, fatal=_import_message(exc.module, exc.spec, "plug-in", exc.reason, exc.looked_in),
                        fatal_key=exc.key or "plug-in")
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
               max_time_s=_max_time(task))
    return rec


def _check_fatal(rec: dict[str, Any], fix: str) -> dict[str, Any]:
    """``rec``, or the sweep stops here: a worker could not import a plug-in (one line: which, where, the fix)."""
    if rec.get("fatal"):
        raise UserError(f"{rec['fatal']}; {fix}", key=rec.get("fatal_key"))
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
    pack = _Packer()
    tasks = map(pack, tasks)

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
                on_record(_check_fatal(rec, FIX_LOCAL))
            if broken:
                # every other future of a broken pool fails too: collect them, then start a new pool
                for f in list(in_flight):
                    t = in_flight.pop(f)
                    try:
                        rec = f.result()
                    except BrokenProcessPool:
                        suspects.append(t)
                        continue
                    on_record(_check_fatal(rec, FIX_LOCAL))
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
        raise UserError("needs dask distributed (pip install distributed)", key="--scheduler") from None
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
        tasks = map(_Packer(), tasks)
        exhausted = False
        sent: dict[str, str] = {}  # plug-in modules sent to the workers: name -> path

        def refill():
            nonlocal exhausted
            if exhausted:
                return
            new, exhausted = _take(tasks, capacity() - len(owner))
            for spec in new:
                sc = spec["scenario"]
                _upload_plugins(client, [*(sc.sources if isinstance(sc, PackedScenario) else ()),
                                         *observer_sources(spec)], sent)
                fut = client.submit(_dask_run, spec, pure=False,
                                    key=f"cosim-trial-{spec['config']}-{spec['trial']}-{os.urandom(4).hex()}")
                owner[fut] = spec
                ac.add(fut)

        try:
            refill()
            while owner:
                fut = next(ac)
                spec = owner.pop(fut)
                try:
                    rec = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker or a lost connection
                    rec = _failed_record(spec, f"{type(exc).__name__}: {exc}", 1)
                fut.release()
                on_record(_check_fatal(rec, FIX_DASK))
                refill()
        except BaseException:  # a fatal record, Ctrl-C: the trials still queued are not wanted any more
            try:
                client.cancel(list(owner))
            except Exception:  # noqa: BLE001
                pass
            raise
    finally:
        client.close()


def _upload_plugins(client, sources: list[PluginSource], sent: dict[str, str]) -> None:
    """Send the plug-in modules ``sources`` to every worker of ``client``'s cluster, now and as they join (Dask's
    ``UploadFile`` worker plug-in: written into each worker's folder, which is on its ``sys.path``, and imported
    there, replacing an older copy); a package is sent as a zip of its ``.py`` files. ``sent`` records what was
    sent (each module once per sweep). A worker that cannot import one stops the sweep (a UserError)."""
    import tempfile
    import zipfile

    from distributed.diagnostics.plugin import UploadFile

    for src in sources:
        if sent.get(src.module) == src.path:
            continue
        if sent.get(src.module) is not None:
            raise UserError(f"two plug-in modules named {src.module!r}: {sent[src.module]} and {src.path}; a "
                            "worker process can import only one of them", key="--scheduler")
        with tempfile.TemporaryDirectory(prefix="cosim-upload-") as tmp:
            path = src.path
            if src.is_package:  # zipimport reads a package from a zip on sys.path
                path = os.path.join(tmp, f"{src.module}.zip")
                with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
                    root = os.path.dirname(src.path)
                    for dirpath, dirs, files in os.walk(src.path):
                        dirs[:] = [d for d in dirs if d != "__pycache__"]
                        for fn in files:
                            if fn.endswith(".py"):
                                full = os.path.join(dirpath, fn)
                                z.write(full, os.path.relpath(full, root))
            name = f"cosim-plugin-{src.module}"  # one per module: sending it again replaces (and reloads) it
            try:
                client.register_plugin(UploadFile(path, load=True), name=name)
            except Exception as exc:  # noqa: BLE001 - the module failed to import on a worker
                try:  # workers that join later would fail on it too
                    client.unregister_worker_plugin(name)
                except Exception:  # noqa: BLE001
                    pass
                raise UserError(f"the Dask workers cannot import the plug-in module {src.module!r} ({src.path}) "
                                f"that cosim sent them: {type(exc).__name__}: {exc}; {FIX_DASK}",
                                key="--scheduler") from None
        sent[src.module] = src.path
