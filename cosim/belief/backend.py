"""The belief backend: every UAV's belief for one trial, behind the four calls the engine's loop makes.

:class:`BeliefBackend` owns the particle bank (:mod:`cosim.belief.particles`), the edge pmfs, the fusion
rule's comms ticks (:mod:`cosim.belief.rules`) and where the kernels run: on the loop's thread, split over
threads by UAV row, or on the belief worker beside the loop (:mod:`cosim.belief.worker`). The loop calls

- :meth:`~BeliefBackend.frame` at each camera frame (predict, correct, resample, histogram: eq. 3-6),
- :meth:`~BeliefBackend.comms` at each comms tick (the radio's deliveries, then the rule: eq. 13, 27-28),
- :meth:`~BeliefBackend.sync` before anything reads a belief (a plan, an observer, the end of a step),

and reads :attr:`~BeliefBackend.edge_pmf` (what planners and observers see), :attr:`~BeliefBackend.pmf` (the
pmfs over the belief's cells, which messages carry and rules fuse: the edges, or with ``comms.bins_m`` the
sub-edge bins of :mod:`cosim.belief.bins`) and :attr:`~BeliefBackend.bank`. Each call takes a completion (a
function) that the backend calls once its work is done, in the order the calls were made: at once on the
loop's thread, or at the next :meth:`sync` when the worker took the work. The loop therefore never knows
where the kernels ran, and the results are the same bit for bit either way (every row draws only from its
UAV's generator; the radio's draws come from its own).

A rule lets the worker take its comms tick by declaring the kernel its :meth:`~cosim.belief.rules.FusionRule.fuse`
equals (:meth:`~cosim.belief.rules.FusionRule.kernel`); the backend never looks at a rule's type.

Where the kernels run (:func:`choose_mode`, a function of the team, the rule and the machine): the worker needs
two threads and a second core that is free; a trial that finds the machine busy (:class:`~cosim.common.threads.
CoreMonitor`) moves its kernels back to the loop's thread at the next periodic check, and back to the worker
when the core is free again (docs/benchmarks.md has the measurements behind it).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from cosim.agents.camera import CameraFrame
from cosim.agents.radio import Radio
from cosim.belief.bank import ParticleBank
from cosim.belief.rules import FusionRule, Messages
from cosim.belief.worker import WORKER_MAX_UAVS, BeliefWorker
from cosim.common.arrays import frozen
from cosim.common.errors import ComponentError

#: where a trial's belief kernels run
MODES = ("serial", "rows", "worker")

#: free cores (beside the loop's own) below which a trial keeps its kernels on the loop's thread: the second
#: thread would share a core with another process and the two spinning waits would slow both (issue 28)
MIN_FREE_CORES = 0.6


def choose_mode(n_uavs: int, threads: int, worker_kernel: int | None, free_cores: float, *,
                timed: bool = False, worker: str = "auto") -> str:
    """Where a team's belief kernels run, as a function of its inputs.

    ``threads``: the threads a trial may use (``COSIM_THREADS``); ``worker_kernel``: the kernel the fusion rule
    declares for this team (None: its comms tick runs in Python); ``free_cores``: the cores free beside the
    loop's own, as measured (:class:`~cosim.common.threads.CoreMonitor`; ``inf`` when unmeasured);
    ``timed``: a stage timer watches (the stages must not overlap); ``worker``: ``COSIM_WORKER``
    (:func:`worker_setting`): ``"auto"``, ``"on"`` (the worker wherever it can run, whatever the load: for
    tests and comparisons) or ``"off"`` (never: the rows split, for comparison; the results are the same).

    - ``"serial"``: one thread; or a busy machine (fewer than :data:`MIN_FREE_CORES` free), unless ``"on"``;
      or one UAV without the worker;
    - ``"worker"``: the frames and the rule's kernel beside the loop, for teams up to :data:`WORKER_MAX_UAVS`;
    - ``"rows"``: the kernels' UAV rows split over the threads (larger teams, rules without a kernel).
    """
    if threads < 2:
        return "serial"
    if worker == "on" and not timed and 1 <= n_uavs <= WORKER_MAX_UAVS and worker_kernel is not None:
        return "worker"
    if free_cores < MIN_FREE_CORES and worker != "on":
        return "serial"
    if worker == "auto" and not timed and 1 <= n_uavs <= WORKER_MAX_UAVS and worker_kernel is not None:
        return "worker"
    return "rows" if n_uavs >= 2 else "serial"


def worker_setting() -> str:
    """``COSIM_WORKER``: unset or ``auto`` (measured), ``1``/``on`` (always where it can), ``0``/``off`` (never)."""
    v = os.environ.get("COSIM_WORKER", "auto").strip().lower()
    return {"1": "on", "on": "on", "0": "off", "off": "off"}.get(v, "auto")


@dataclass(frozen=True)
class CommsResult:
    """What a comms tick did: the time, who got whose message, the messages (None when nothing was delivered and
    the rule did not run) and the rule's answer (bool (U,): whose belief changed; or int (U,): its own count
    of fusions; None when it did not run)."""

    t: float
    delivered: np.ndarray
    messages: Messages | None
    fused: np.ndarray | None


class BeliefBackend:
    """Every UAV's belief in one trial (module docstring).

    ``bank`` is None when no planner uses a belief: then no filter, no fusion and no messages run. ``radio``
    delivers the messages; ``rule`` (set up by the caller) fuses them; an exception in the rule's code is a
    :class:`~cosim.common.errors.ComponentError` naming ``rule_name`` and the time.
    """

    def __init__(self, bank: ParticleBank | None, rule: FusionRule, radio: Radio, *, frame_dt: float,
                 observe: bool, threads: int, free_cores: float = float("inf"), timed: bool = False,
                 rule_name: str | None = None):
        self.bank = bank
        self.rule = rule
        self.rule_name = rule_name or type(rule).__name__
        self.radio = radio
        self.U = radio.U
        self.frame_dt = float(frame_dt)
        self.observe = bool(observe)
        self.threads = int(threads)
        self.timed = bool(timed)
        #: (U, B) the UAVs' pmfs over the cells (bank.bins: the edges, or sub-edge bins), or None without filters
        self.pmf: np.ndarray | None = None if bank is None else bank.histogram()
        self._edge_pmf: np.ndarray | None = None  # edge_pmf's sums of the bins, until the pmfs change
        self._kernel = rule.kernel(self.U) if bank is not None else None
        self._worker: BeliefWorker | None = None
        self._pending: list[tuple[Callable, tuple]] = []  # completions of the worker's jobs, in order
        self._posted_frame = False
        self.mode: str | None = None  #: one of :data:`MODES` (set by :meth:`retune`)
        self.switches = 0  #: how often the trial moved its kernels (a busy machine, then a free one)
        self.retune(free_cores)

    # ------------------------------------------------------------ where the kernels run
    def retune(self, free_cores: float) -> str:
        """Choose where the kernels run from now on (:func:`choose_mode`), given the free cores measured; a
        change waits for the worker's jobs first. Returns the mode."""
        mode = "serial" if self.bank is None else choose_mode(self.U, self.threads, self._kernel, free_cores,
                                                              timed=self.timed, worker=worker_setting())
        if mode == self.mode:
            return mode
        self.sync()
        if self.mode == "worker":
            self._close_worker()
        self.switches += self.mode is not None
        self.mode = mode
        if self.bank is not None:
            self.bank.parallel = mode == "rows"
        if mode == "worker":
            self._worker = BeliefWorker(self.bank, self.frame_dt, self.observe, mode=self._kernel)
        return mode

    @property
    def edge_pmf(self) -> np.ndarray | None:
        """(U, E) the UAVs' edge pmfs (eq. 6): :attr:`pmf` itself, or with sub-edge bins each edge's bins summed."""
        if self.pmf is None or not self.bank.bins.on:
            return self.pmf
        if self._edge_pmf is None:
            self._edge_pmf = self.bank.edge_pmf(self.pmf)
        return self._edge_pmf

    @property
    def on_worker(self) -> bool:
        """The kernels run on the belief worker (:mod:`cosim.belief.worker`) now."""
        return self._worker is not None

    # ------------------------------------------------------------ the loop's calls
    def frame(self, fr: CameraFrame, then: Callable[[np.ndarray], Any] | None = None,
              measure: tuple[float, float, float] | None = None) -> None:
        """One camera frame of every filter (``fr``: the team's frame; its likelihood factors apply when the
        cameras are on); ``then(pmf)`` (the edge pmfs) once the pmfs are the frame's. ``measure``: (x, y, r) of
        the car, for the frame to estimate where the beliefs put it (:meth:`ParticleBank.set_measure`)."""
        if self.bank is None:
            return
        lk = (fr.lk_in, fr.lk_out) if self.observe else None
        if self._worker is not None:
            self.sync()
            if measure is not None:
                self.bank.set_measure(*measure)
            self._worker.post_frame(lk, fr.xy, fr.yaw, fr.half_along, fr.half_across, fr.alt)
            self._posted_frame = True
            self._pending.append((self._frame_done, (then,)))
            return
        if measure is not None:
            self.bank.set_measure(*measure)
        self.pmf = self.bank.frame(self.frame_dt, lk, fr.xy, fr.yaw, fr.half_along, fr.half_across, fr.alt,
                                   parallel=self.mode == "rows")
        self._edge_pmf = None
        if then is not None:
            then(self.edge_pmf)

    def _frame_done(self, then) -> None:
        self._worker.wait(1)
        self.pmf = self._worker.hist_pre.copy()
        self._edge_pmf = None
        if then is not None:
            then(self.edge_pmf)

    def comms(self, t: float, xyz: np.ndarray, frames: tuple = (), extra_bytes: np.ndarray | None = None,
              then: Callable[[CommsResult], Any] | None = None) -> None:
        """One comms tick at time ``t``, the team at ``xyz``: each UAV's message (its pmf snapshot as the rule
        says, plus ``extra_bytes`` per sender, e.g. its plan), the radio's deliveries, then the rule's fusion;
        ``frames`` are the team's camera frames since the last tick. ``then(result)`` once it is done."""
        if self.bank is None:  # no belief: no messages either (the random baselines)
            return
        radio = self.radio
        if self._worker is not None and self._posted_frame:  # the worker fuses right after its frame
            attempted, delivered = radio.links_now(xyz)
            if delivered.any():
                self._worker.post_fuse(delivered)
            self._pending.append((self._comms_done, (t, xyz, frames, extra_bytes, attempted, delivered, then)))
            return
        self.sync()
        counts, nbytes = self._outgoing(t, self.pmf, frames, extra_bytes)
        delivered, payload = radio.deliver(xyz, self.pmf, counts, nbytes)
        self._fuse(t, xyz, frames, delivered, payload, False, then)

    def _rule_failed(self, t: float, exc: Exception) -> ComponentError:
        return ComponentError(f"fusion rule {self.rule_name!r} at t = {t:.2f} s: {type(exc).__name__}: {exc}")

    def _outgoing(self, t, pmf, frames, extra_bytes):
        try:
            counts, nbytes = self.rule.outgoing(pmf, frames)
        except Exception as exc:
            raise self._rule_failed(t, exc) from exc
        if extra_bytes is not None:
            if nbytes is None:
                nbytes = 8 * np.count_nonzero(pmf > 0, axis=1)
            nbytes = np.asarray(nbytes) + extra_bytes
        return counts, nbytes

    def _comms_done(self, t, xyz, frames, extra_bytes, attempted, delivered, then) -> None:
        counts, nbytes = self._outgoing(t, self.pmf, frames, extra_bytes)
        payload = self.radio.account(attempted, delivered, self.pmf, counts, nbytes)
        self._fuse(t, xyz, frames, delivered, payload, True, then)

    def _fuse(self, t, xyz, frames, delivered, payload, on_worker: bool, then) -> None:
        """The rule's part of a comms tick, or with ``on_worker`` the worker's results of it (the worker fused
        the deliveries drawn when the tick was posted, the same arrays)."""
        if not delivered.any() and self.rule.needs_delivery:
            result = CommsResult(t, delivered, None, None)
        else:
            msgs = Messages(t, frozen(delivered), frozen(payload), frozen(xyz), frames)
            try:
                fused = self._worker_fusion() if on_worker else np.asarray(self.rule.fuse(self.bank, self.pmf, msgs))
            except Exception as exc:
                raise self._rule_failed(t, exc) from exc
            self._edge_pmf = None  # (the rule changed the pmfs in place)
            result = CommsResult(t, delivered, msgs, fused)
        if then is not None:
            then(result)

    def _worker_fusion(self) -> np.ndarray:
        """The worker's fusion of a comms tick: the pmfs after it, collapsed rows restarted (as
        :meth:`ParticleBank.fuse_inboxes` does), and which receivers got anything."""
        w = self._worker
        w.wait()
        self.pmf = w.hist.copy()
        self.bank.restart_collapsed(self.pmf, w.ok)
        return w.got.copy()

    def sync(self) -> None:
        """Wait for the worker's jobs and run their completions in order (the frame's, then the comms tick's)."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        self._posted_frame = False
        for fn, args in pending:
            fn(*args)

    def close(self) -> None:
        """Wait for what runs (if nothing failed) and release the worker's thread."""
        try:
            self.sync()
        finally:
            self._close_worker()

    def abort(self) -> None:
        """Drop what is pending and release the worker's thread (a failed trial)."""
        self._pending = []
        self._posted_frame = False
        self._close_worker()

    def _close_worker(self) -> None:
        w, self._worker = self._worker, None
        if w is not None:
            w.close()


def threads_now() -> int:
    """The threads the compiled kernels may use in this process now (``numba.get_num_threads``)."""
    return int(numba.get_num_threads())
