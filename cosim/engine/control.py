"""Who may run and how a run stops: one live trial per process (:class:`LiveSimulationError`) and Ctrl-C made
cooperative (:class:`Interruptible`)."""

from __future__ import annotations

import signal
import threading


class LiveSimulationError(RuntimeError):
    """A second live Simulation in one process (libsumo runs one simulation per process)."""


class Interruptible:
    """Ctrl-C during a trial, made cooperative (a context manager; :meth:`Simulation.run` enters one).

    While a trial runs in the main thread with Python's default SIGINT handler, a first SIGINT only
    sets ``requested`` and the loop ends the trial as "interrupted" at its next event (within 5 ticks
    by default; at the first event if it came while the network loaded or the trial was set up); a
    second one raises KeyboardInterrupt at once. An exception raised asynchronously inside a compiled
    kernel's argument handling (numba unboxing a Generator runs Python code) can crash the process;
    a flag cannot. Entered inside another one (``run_trial`` and sweeps enter one before they build the
    trial, so a Ctrl-C while modules import or the network loads is cooperative too), it shares the
    outer one's flag."""

    def __init__(self) -> None:
        self._requested = False
        self._prev = None
        self._outer: "Interruptible | None" = None

    @property
    def requested(self) -> bool:
        return self._requested or (self._outer is not None and self._outer.requested)

    def _handler(self, signum, frame) -> None:
        if self._requested:
            raise KeyboardInterrupt
        self._requested = True

    def __enter__(self) -> "Interruptible":
        if threading.current_thread() is threading.main_thread():
            current = signal.getsignal(signal.SIGINT)
            if current is signal.default_int_handler:
                self._prev = signal.signal(signal.SIGINT, self._handler)
            elif isinstance(getattr(current, "__self__", None), Interruptible):
                self._outer = current.__self__
        return self

    def __exit__(self, *exc) -> None:
        if self._prev is not None:
            signal.signal(signal.SIGINT, self._prev)
            self._prev = None
        self._outer = None
