"""Processes as Linux's /proc shows them, for tests of what a command leaves behind and what it costs: the
descendants of a process (followed while it runs, so that children it orphans are still known), which of them
are still alive, the CPU time they used, and a bounded busy process that loads a core."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time

TICKS = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> tuple[int, str, int, float] | None:
    """(parent pid, state, start time in ticks, CPU seconds) of ``pid``, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    rest = text.rsplit(")", 1)[1].split()
    return int(rest[1]), rest[0], int(rest[19]), (int(rest[11]) + int(rest[12])) / TICKS


def _table() -> dict[int, tuple[int, str, int, float]]:
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit() and (st := _stat(int(name))) is not None:
            out[int(name)] = st
    return out


def descendants(pid: int, table: dict | None = None) -> dict[int, int]:
    """The live descendants of ``pid``: pid -> start time (a pid that is reused later has another one)."""
    table = _table() if table is None else table
    found, frontier = {}, {pid}
    while frontier:
        frontier = {p for p, st in table.items() if st[0] in frontier and p not in found and p != pid}
        found.update({p: table[p][2] for p in frontier})
    return found


def alive(procs: dict[int, int]) -> list[int]:
    """Which of ``procs`` (pid -> start time) still run (a zombie has ended)."""
    out = []
    for pid, start in procs.items():
        st = _stat(pid)
        if st is not None and st[2] == start and st[1] not in "ZX":
            out.append(pid)
    return out


def wait_gone(procs: dict[int, int], timeout_s: float = 5.0) -> list[int]:
    """Wait up to ``timeout_s`` for ``procs`` to end; returns those still alive."""
    deadline = time.monotonic() + timeout_s
    while (left := alive(procs)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def cpu_seconds(pids) -> float:
    """CPU time (user + system) used so far by ``pids``, seconds."""
    return sum(st[3] for p in pids if (st := _stat(p)) is not None)


class Watch:
    """Follows the descendants of the processes given to :meth:`add`, every ``period_s`` (one thread, one pass
    over /proc for all of them), until :meth:`stop`; ``seen[pid]`` holds every descendant of ``pid`` met, so a
    child that the process orphans before it exits is still on the list."""

    def __init__(self, period_s: float = 0.02):
        self.seen: dict[int, dict[int, int]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period_s,), daemon=True)
        self._thread.start()

    def add(self, pid: int, found: dict[int, int] | None = None) -> None:
        """Follow ``pid`` (and note ``found``, descendants of it met elsewhere)."""
        with self._lock:
            self.seen.setdefault(pid, {}).update(found or {})

    def of(self, pid: int) -> dict[int, int]:
        """Every descendant of ``pid`` met so far."""
        with self._lock:
            return dict(self.seen.get(pid, {}))

    def _run(self, period_s: float) -> None:
        while not self._stop.is_set():
            table = _table()
            with self._lock:
                for pid, seen in self.seen.items():
                    seen.update(descendants(pid, table))
            self._stop.wait(period_s)

    def stop(self) -> dict[int, dict[int, int]]:
        self._stop.set()
        self._thread.join()
        return self.seen


@contextlib.contextmanager
def busy_core(seconds: float = 60.0):
    """A second process spinning on one core for at most ``seconds`` (it stops by itself), killed on exit."""
    code = f"import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()
