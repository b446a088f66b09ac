"""Executors of a sweep's trials: local worker processes or a Dask cluster.

Trials run in worker processes (``ProcessPoolExecutor``, "spawn" context, one per core by default,
:func:`run_local`), or on a Dask cluster (:func:`run_dask`, ``cosim sweep --scheduler``). Each worker
process keeps one :class:`cosim.engine.Runner` in the module variable ``_RUNNER`` so SUMO start-up and
network loading are paid once per worker. Workers return plain record dicts (:func:`run_task`); only
the client writes the store. The functions a worker runs (:func:`run_task`, :func:`_worker_init`,
:func:`_dask_run`) live at module level here, so a spawned process or a Dask worker can import them.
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
