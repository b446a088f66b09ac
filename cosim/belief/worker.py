"""The belief worker: a second thread that runs the filters' compiled kernels while the engine's Python goes on.

A small team's trial gains little from splitting its UAV rows over two threads: each kernel call is short,
and the engine's serial rest between them (SUMO, flight, the camera model, the radio, the loop) takes about
as long as the kernels. :class:`BeliefWorker` overlaps the two instead. The engine posts a camera frame
(and, at a comms tick, the Hellinger fusion that follows it) and goes on with the next interval's flight
and SUMO step, while a second thread runs the frame's rows (:func:`~cosim.belief.particles.frame_row`), then
the fusion's (:func:`~cosim.belief.particles.fuse_row`). When the engine must wait (:meth:`BeliefWorker.wait`,
before anything reads a belief: a plan, the end of a step), it claims rows too, from the other end. Every
row draws only from its UAV's generator and writes only its own slices, so the result is the one thread
gives, bit for bit.

The second thread never takes the GIL while it serves: it sits inside one compiled ``nogil`` loop and
spins on a job counter (atomic loads and stores, a CPU ``pause`` between polls), so a hand-off costs no
system call. (Waking a sleeping thread through the OS, or passing the GIL, cost 0.1-0.7 ms per hand-off in
the VMs this was measured on, longer than a frame.) After :data:`IDLE_S` without work it parks on an event,
and the next post wakes it.
"""

from __future__ import annotations

import math
import threading
import time
import weakref
from collections import namedtuple

import numba
import numpy as np

import cosim.common.kernel_cache  # noqa: F401 - before the first kernel: keys the cache on every kernel source
from cosim.belief.atomics import atomic_cas as _cas
from cosim.belief.atomics import atomic_load as _load
from cosim.belief.atomics import atomic_store as _store
from cosim.belief.atomics import backoff as _backoff
from cosim.belief.atomics import fetch_add as _fetch_add
from cosim.belief.bank import ParticleBank
from cosim.belief.frames import CHANNEL, FOLD, JOINT, frame_row, fuse_row
from cosim.belief.channel import channel_out
from cosim.belief.structs import FILTER_FIELDS, FUSE_FIELDS, LOOK_FIELDS, row_cells
from cosim.common.structs import KernelStruct, Proxy, declare
from cosim.world.network import NET_FIELDS

# The worker's copies of the kernels' structs, passed by value: the same fields over the same arrays, as named
# tuples instead of numba StructRefs. Through a StructRef a kernel reads its fields from the struct's heap memory;
# on the worker, beside the loop's Python, that made a camera frame and comms tick 25-35 % slower (downtown
# A4D100P3, interleaved against the arrays-as-arguments worker of 8395d7e), and by value the worker is as fast as
# it was. The row kernels take either (numba compiles each).
FilterByValue = namedtuple("FilterByValue", FILTER_FIELDS)
NetByValue = namedtuple("NetByValue", NET_FIELDS)
LookByValue = namedtuple("LookByValue", LOOK_FIELDS)
FuseByValue = namedtuple("FuseByValue", FUSE_FIELDS)


class JobBoxType(KernelStruct):
    pass


class JobBox(Proxy):
    """The generators and the by-value job in one struct, for the waiting loop's calls (:func:`_help_boxed`):
    numba's dispatch unboxes a struct as one pointer, while the job's tuples hold some fifty arrays, which cost
    ~12.5 us to unbox at every wait (two a camera frame: 6 % of a frame at A4D100P3 on the centro map)."""


declare(JobBoxType, JobBox, ("gens", "job"))


@numba.njit(cache=True)
def make_job_box(gens, job):  # pragma: no cover
    """A :class:`JobBox` over ``gens`` and ``job`` (:attr:`BeliefWorker.job`)."""
    return JobBox(gens, job)

# ctrl slots (int64): jobs posted and done so far, the worker's state, a stop request, the kinds of the
# two job slots (a job's kind is in slot seq % 2: at most two jobs are outstanding), the open phase and its
# rows left to claim (phase << 2 ROW_BITS | lo << ROW_BITS | hi: rows lo .. hi - 1; phase 2 seq for a job's
# frame, 2 seq + 1 for its fusion), the phase's rows finished
POSTED, DONE, STATE, STOP, KIND0, CLAIM, FINISHED = 0, 1, 2, 3, 4, 6, 7
ROW_BITS = 20
ROW_MASK = (1 << ROW_BITS) - 1
RUNNING, PARKED, STOPPED, FAILED = 0, 1, 2, 3
FRAME, FUSE = 1, 2
#: wall time an idle worker polls before it parks, s (longer than the loop's Python between two frames)
IDLE_S = 0.002

#: teams up to this size run their filters on the belief worker when the trial has two threads or more; larger
#: teams split their rows over the threads (:func:`~cosim.belief.particles.parallel_rows`): at 50 UAVs the two
#: were even, and the worker's copies of the pmfs grow with U·E (docs/benchmarks.md)
WORKER_MAX_UAVS = 32

@numba.njit(nogil=True, cache=True)
def _post(ctrl, kind):  # pragma: no cover
    """Post one job of ``kind`` (its inputs already written); returns the worker's state after the post."""
    seq = ctrl[POSTED] + 1
    ctrl[KIND0 + (seq & 1)] = kind
    _store(ctrl, POSTED, seq)
    return _load(ctrl, STATE)


@numba.njit(nogil=True, cache=True)
def _wait(ctrl, seq, polls):  # pragma: no cover
    """Poll up to ``polls`` times for job ``seq`` to be done (or the worker to stop); returns jobs done."""
    for n in range(polls):
        done = _load(ctrl, DONE)
        if done >= seq or _load(ctrl, STATE) >= STOPPED:
            return done
        _backoff(n)
    return _load(ctrl, DONE)


@numba.njit(nogil=True, cache=True)
def _row(phase, i, gens, job):  # pragma: no cover
    """Row ``i``'s part of a job: its camera frame (even ``phase``: :func:`frame_row`, then the pmf as the
    radio carries it, float32, and its square root for the fold), or its comms tick (odd: :func:`fuse_row`).
    ``job`` is :attr:`BeliefWorker.job`."""
    F, net, look, hist, hist_pre, payload, X, delivered, mode, dt, ssd, observe = job
    gen = gens[i]
    if phase & 1 == 0:
        frame_row(gen, i, F, hist, net, look, dt, ssd, observe)
        sqrt_payload = X.sqrt_payload
        for e in range(hist.shape[1]):
            hist_pre[i, e] = hist[i, e]
            q = np.float32(hist[i, e])
            payload[i, e] = q
            # (as senders_pmfs: only senders' rows are read)
            sqrt_payload[i, e] = math.sqrt(np.float64(q))
        if mode == CHANNEL:  # the row's news for each team mate, from its particles as it sends them (and the
            B = hist.shape[1]  # frame's histogram: their sums per cell)
            cells = np.empty(F.edge.shape[1], dtype=F.edge.dtype)
            channel_out(i, F, X.ratio, row_cells(F, i, cells), np.empty(B), np.empty(B), hist[i])
    else:
        acc = np.empty(hist.shape[1])
        fuse_row(gen, i, mode, F, net, hist, delivered, X, acc)


@numba.njit(nogil=True, cache=True)
def _claim(ctrl, front, gens, job):  # pragma: no cover
    """Claim a row of the open phase and run it: the worker takes rows from the front, the waiting loop from
    the back (so each row mostly stays in one core's cache); False when none is left to claim."""
    c = _load(ctrl, CLAIM)
    phase, lo, hi = c >> (2 * ROW_BITS), (c >> ROW_BITS) & ROW_MASK, c & ROW_MASK
    if phase == 0 or lo >= hi:
        return False
    if front:
        if not _cas(ctrl, CLAIM, c, c + (1 << ROW_BITS)):
            return True
        i = lo
    else:
        if not _cas(ctrl, CLAIM, c, c - 1):
            return True
        i = hi - 1
    _row(phase, i, gens, job)
    _fetch_add(ctrl, FINISHED, 1)
    return True


@numba.njit(nogil=True, cache=True)
def _serve(ctrl, spin_limit, gens, job):  # pragma: no cover
    """The worker's loop: run the posted jobs in order, each a phase of rows claimed one at a time (the
    waiting loop claims rows too, :func:`_help`); 0 when asked to stop, 1 when it parks (idle)."""
    done = _load(ctrl, DONE)
    idle = 0
    U = job[3].shape[0]
    while True:
        if _load(ctrl, POSTED) == done:
            if _load(ctrl, STOP) != 0:
                return 0
            idle += 1
            if idle > spin_limit:
                _store(ctrl, STATE, PARKED)
                if _load(ctrl, POSTED) == done:  # (a post after this is seen by its poster, who wakes us)
                    return 1
                _store(ctrl, STATE, RUNNING)
                idle = 0
            _backoff(idle)
            continue
        idle = 0
        seq = done + 1
        phase = 2 * seq + (0 if ctrl[KIND0 + (seq & 1)] == FRAME else 1)
        _store(ctrl, FINISHED, 0)
        _store(ctrl, CLAIM, (phase << (2 * ROW_BITS)) | U)  # open the phase's rows: 0 .. U - 1 to claim
        while _claim(ctrl, True, gens, job):
            pass
        n = 0
        while _load(ctrl, FINISHED) < U:  # rows the other thread claimed
            if _load(ctrl, STOP) != 0:  # (it failed in one: the job will never be done)
                return 0
            _backoff(n)
            n += 1
        done = seq
        _store(ctrl, DONE, seq)


@numba.njit(nogil=True, cache=True)
def _help(ctrl, seq, polls, gens, job):  # pragma: no cover
    """The waiting side: claim and run rows until job ``seq`` is done (or the worker stops, or ``polls``
    polls found nothing to do); returns jobs done."""
    n = 0
    while n < polls:
        done = _load(ctrl, DONE)
        if done >= seq or _load(ctrl, STATE) >= STOPPED:
            return done
        # a row to claim? (only then the call that takes the job: passing it touches the job's reference counts,
        # which sit beside the data the worker's rows read)
        c = _load(ctrl, CLAIM)
        if (c >> (2 * ROW_BITS)) != 0 and ((c >> ROW_BITS) & ROW_MASK) < (c & ROW_MASK):
            _claim(ctrl, False, gens, job)
        else:
            _backoff(n)
            n += 1
    return _load(ctrl, DONE)


@numba.njit(nogil=True, cache=True)
def _help_boxed(ctrl, seq, polls, box):  # pragma: no cover
    """:func:`_help` with the generators and the job taken from a :class:`JobBox` (a cheap call from Python)."""
    return _help(ctrl, seq, polls, box.gens, box.job)


@numba.njit(nogil=True, cache=True)
def _spin(ctrl, n):  # pragma: no cover
    """``n`` polls as an idle :func:`_serve` makes them (for the calibration)."""
    seen = 0
    for k in range(n):
        seen += _load(ctrl, POSTED) + _load(ctrl, STOP)
        _backoff(k)
    return seen


_IDLE_POLLS: int | None = None


def idle_polls() -> int:
    """How many idle polls take :data:`IDLE_S` on this machine (a CPU's ``pause`` lasts 10-140 cycles, by
    model), measured once per process."""
    global _IDLE_POLLS
    if _IDLE_POLLS is None:
        ctrl, n = np.zeros(8, dtype=np.int64), 20_000
        _spin(ctrl, 100)
        t0 = time.perf_counter()
        _spin(ctrl, n)
        dt = max(time.perf_counter() - t0, 1e-6)
        _IDLE_POLLS = int(min(max(n * IDLE_S / dt, 1_000), 10_000_000))
    return _IDLE_POLLS


@numba.njit(nogil=True, cache=True)
def _store_py(ctrl, idx, val):  # pragma: no cover
    _store(ctrl, idx, val)


class _Server:
    """A thread that serves one :class:`BeliefWorker` at a time (its ``slot``), then waits for the next: one
    per process, reused trial after trial (starting a thread costs about a millisecond, a short trial's
    twentieth); a second worker alive at the same time gets a thread of its own (``once``)."""

    def __init__(self, once: bool = False):
        self.wake = threading.Event()
        self.slot: tuple | None = None  # (ctrl, args, errors) of the worker being served
        self.once = once
        self.thread = threading.Thread(target=self._run, name="cosim-belief", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            self.wake.wait()
            self.wake.clear()
            slot = self.slot
            if slot is None:
                continue
            ctrl, args, errors = slot
            while True:  # serve; park on ``wake`` when idle; leave the slot when stopped or failed
                _store_py(ctrl, STATE, RUNNING)
                try:
                    r = _serve(ctrl, idle_polls(), *args)
                except BaseException as exc:  # noqa: BLE001 - handed to the engine by BeliefWorker.wait
                    errors.append(exc)
                    r = -1
                if r != 1:
                    self.slot = None
                    _store_py(ctrl, STATE, STOPPED if r == 0 else FAILED)
                    break
                self.wake.wait()
                self.wake.clear()
            if self.once:
                return


_SERVER: _Server | None = None
_SERVER_LOCK = threading.Lock()


def _serve_with(slot: tuple) -> _Server:
    """Hand ``slot`` to this process's server thread (or, if it serves another worker, to a new one)."""
    global _SERVER
    with _SERVER_LOCK:
        if _SERVER is None or not _SERVER.thread.is_alive():  # (also after a fork: the child has no thread)
            _SERVER = _Server()
        srv = _SERVER if _SERVER.slot is None else _Server(once=True)
        srv.slot = slot
    srv.wake.set()
    return srv


def _request_stop(ctrl, wake) -> None:
    _store_py(ctrl, STOP, 1)
    wake.set()


class BeliefWorker:
    """Runs ``bank``'s camera frames (and the Hellinger fusion after them) on a second thread.

    ``frame_dt`` and ``observe`` are the trial's (one frame length; whether the cameras correct), ``joint``
    the fusion's mode (:meth:`ParticleBank.fuse_inboxes`). :meth:`post_frame` starts a frame of every row;
    :meth:`post_fuse` (right after it) the comms tick on that frame's pmfs; :meth:`wait` returns when both are
    done and leaves the results in :attr:`hist_pre` (the frame's pmfs), :attr:`hist` (the pmfs after fusion),
    :attr:`got` and :attr:`ok` (as :meth:`ParticleBank.fuse_inboxes` and its collapse check have them). Nothing
    may touch the bank between a post and the wait. :meth:`close` (or garbage collection) releases the thread.
    """

    def __init__(self, bank: ParticleBank, frame_dt: float, observe: bool, joint: bool = False, mode: int | None = None):
        U, E = bank.U, bank.n_bins
        self.bank = bank
        self.hist = np.zeros((U, E))
        self.hist_pre = np.zeros((U, E))
        self.delivered = np.zeros((U, U), dtype=np.bool_)
        payload = np.zeros((U, E), dtype=np.float32)
        self.moved, self.ok, self.got = bank.scratch_arrays[4:7]
        #: what the rows of a job read and write (:func:`_row`): the bank, the network, the frame's footprints
        #: (the bank's, filled by post_frame), the pmfs before and after fusion, the payload, the fusion's
        #: scratch, who got whose message, the fusion's mode, the frame's length and speed noise, whether the
        #: cameras correct (the generators are passed apart: a typed List inside a tuple costs numba's
        #: dispatch 0.2 ms a call, alone 1 us)
        # (the structs by value: see FilterByValue)
        self.job = (FilterByValue(*bank.arrays_fields), NetByValue(*bank.net.arrays_fields),
                    LookByValue(*bank.look_arrays), self.hist, self.hist_pre, payload,
                    FuseByValue(*bank.scratch_arrays), self.delivered,
                    (JOINT if joint else FOLD) if mode is None else int(mode), float(frame_dt),
                    bank.sigma_sqrt(frame_dt), bool(observe))
        self._args = (bank.gens, self.job)
        self._box = make_job_box(bank.gens, self.job)  # (the same, for the waits: see JobBox)
        self._ctrl = np.zeros(8, dtype=np.int64)
        self._ctrl[STATE] = PARKED
        self._errors: list[BaseException] = []
        self._server: _Server | None = None
        self._finalizer = None
        self.pending = 0  #: jobs posted and not yet waited for

    def _post(self, kind: int) -> None:
        if self._server is None:
            self._server = _serve_with((self._ctrl, self._args, self._errors))
            self._finalizer = weakref.finalize(self, _request_stop, self._ctrl, self._server.wake)
        if _post(self._ctrl, kind) == PARKED:
            self._server.wake.set()
        self.pending += 1

    def post_frame(self, likelihood, xy, yaw, half_along, half_across, uav_z) -> None:
        """Start a camera frame (the arguments of :meth:`ParticleBank.frame`; ``likelihood`` None: predict only,
        as the worker was built with ``observe``)."""
        if self.pending:
            raise RuntimeError("BeliefWorker.post_frame: wait for the last frame first")
        self.bank.fill_look(likelihood, xy, yaw, half_along, half_across, uav_z)
        self._post(FRAME)

    def post_fuse(self, delivered: np.ndarray) -> None:
        """Start the comms tick of the Hellinger rules on the posted frame's pmfs: ``delivered[j, i]`` whether
        i got j's message (:meth:`ParticleBank.fuse_inboxes`)."""
        if self.pending != 1:
            raise RuntimeError("BeliefWorker.post_fuse: post a frame first")
        self.delivered[:] = delivered
        self._post(FUSE)

    def wait(self, jobs: int | None = None) -> None:
        """Return once every posted job is done (or the first ``jobs`` of those pending: 1, the frame, leaves
        its fusion running); a failure in the worker is raised here."""
        if not self.pending:
            return
        ctrl, seq = self._ctrl, int(self._ctrl[POSTED])
        if jobs is not None and jobs < self.pending:
            seq -= self.pending - jobs
        while True:
            try:
                if _help_boxed(ctrl, seq, 4096, self._box) >= seq:  # (running rows of its own meanwhile)
                    break
            except BaseException:  # a row failed on this thread: the job cannot end; stop the worker
                self._errors.append(None)
                self.close()
                raise
            state = ctrl[STATE]
            if state == FAILED:
                self.pending = 0
                raise RuntimeError("the belief worker failed") from next(e for e in self._errors if e is not None)
            if state == STOPPED:
                raise RuntimeError("the belief worker was closed with jobs pending")
            if state == PARKED:  # (woken by the post; this wait lets it take the GIL to go back to work)
                self._server.wake.set()
        self.pending = int(ctrl[POSTED]) - seq

    def close(self) -> None:
        """Release the thread once the posted jobs are done; the bank is not touched after this returns."""
        if self._finalizer is None:
            return
        ctrl, wake = self._ctrl, self._server.wake
        try:
            if not self._errors:
                self.wait()
        finally:
            self._finalizer()  # the stop request
            self._finalizer = None
            self.pending = 0
            while _wait(ctrl, 1 << 62, 4096) < (1 << 62) and ctrl[STATE] < STOPPED:
                if ctrl[STATE] == PARKED:
                    wake.set()


def compile_kernels(net) -> None:
    """Compile (or load from numba's cache) the worker's loop and its hand-off calls on a two-UAV bank over
    ``net``, both fusion modes; draws nothing from any generator the caller owns."""
    for mode in (FOLD, JOINT, CHANNEL):  # the loop itself, on this thread: asked to stop, it returns at once
        bank = ParticleBank(net, 2, 2, max_speed_mps=1.0, rng=np.random.default_rng(0), channels=mode == CHANNEL)
        w = BeliefWorker(bank, 0.1, True, mode=mode)
        w._ctrl[STOP] = 1
        _serve(w._ctrl, 1, *w._args)
        _help_boxed(w._ctrl, 0, 1, w._box)
    ctrl = np.zeros(8, dtype=np.int64)
    _store_py(ctrl, STATE, STOPPED)
    _post(ctrl, FRAME)
    _wait(ctrl, 1, 1)
    idle_polls()
