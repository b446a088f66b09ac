"""The engine: one search trial, SUMO and the UAV controller in lockstep on one clock, as a steppable object.

Per tick of ``sim.dt`` (the paper's Fig. 2, for every agent at once), in this order, which the results
depend on:

1. the UAVs fly along their paths (:mod:`cosim.agents.uav`); a UAV that reached a junction gets a new
   path from its planner (:mod:`cosim.planning`) at that tick;
2. SUMO moves the target (:mod:`cosim.world.traffic`);
3. every camera period: each camera draws z (:mod:`cosim.agents.camera`) and each filter predicts over
   the frame time, is corrected and resampled when due (:mod:`cosim.belief.particles`); a true positive
   ends the trial (acquisition);
4. every comms period: the radio delivers each UAV's pmf snapshot (:mod:`cosim.agents.radio`) and the
   fusion rule updates the receivers' beliefs (:mod:`cosim.belief.rules`);
5. the observers look (:mod:`cosim.engine.observers`; the Rerun recorder is one, :mod:`cosim.viz`).

Between two events (camera, comms, an observer's period, the periodic check) nothing reads the
target's pose, so SUMO runs the stretch in one call and the UAVs in one kernel call per plan request;
every tick is still integrated and planned at the tick it is due, so stepping tick by tick gives the
same trial as :meth:`Simulation.run`.

On two threads, steps 3 and 4's kernels may run on the belief worker (:mod:`cosim.belief.worker`) while
the loop goes on to the next interval's flight and SUMO step; the loop waits for it (``_sync``) before
anything reads a belief (a plan, the end of a step, the end of the trial), and does the radio's accounting
and the messages then, so the order of every draw and every counter is the one above.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from cosim.agents.camera import Cameras
from cosim.agents.radio import Radio, in_range
from cosim.agents.uav import UAVTeam
from cosim.belief.particles import ParticleBank
from cosim.belief.rules import (SHARED_SUMS_MIN_UAVS, CameraFrame, FusionContext, FusionRule, Hellinger,
                                HellingerJoint, Messages, make_fusion_rule)
from cosim.belief.worker import BeliefWorker, use_worker
from cosim.common.errors import UserError
from cosim.common.threads import set_threads
from cosim.config.scenario import Scenario, load_scenario
from cosim.engine.observers import Observer
from cosim.engine.seeds import make_streams
from cosim.engine.state import Event, State, frozen, readonly
from cosim.engine.summary import agent_counters, failed_summary, outcome, versions
from cosim.planning import ParticleView, PlanView, TeamPlan, make_planner
from cosim.world.cache import scenario_network
from cosim.world.buildings import buildings_and_grid, buildings_path, sight_clear, visible_road
from cosim.world.network import RoadNetwork, load_network
from cosim.world.traffic import Traffic

STATUSES = ("captured", "censored", "interrupted", "failed", "timeout")
CHECK_TICKS = 1024  # ticks between the periodic checks (trial timeout; SUMO's route upkeep happens there too)


class LiveSimulationError(RuntimeError):
    """A second live Simulation in one process (libsumo runs one simulation per process)."""


class ComponentError(RuntimeError):
    """A planner or fusion rule raised: the trial fails, naming the component, the UAV and the time."""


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


def check_start_positions(net: RoadNetwork, start: np.ndarray, source: str | None = None) -> None:
    """A listed start position must lie over the map: within its bounding box grown by 10 % of its size."""
    x0, y0, x1, y1 = net.bbox
    m = 0.1 * net.size_m
    for i, (x, y) in enumerate(start):
        if not (x0 - m <= x <= x1 + m and y0 - m <= y <= y1 + m):
            raise UserError(f"position {i} ({x:g}, {y:g}) is off the network (its map spans x {x0:.0f}..{x1:.0f} m, "
                            f"y {y0:.0f}..{y1:.0f} m)", file=source, key="agents.start")


def compile_kernels(net: RoadNetwork, belief_worker: bool | None = None) -> None:
    """Compile (or load from numba's cache) every kernel of the loop: the first run after an install
    pays it as start-up, not loop time. The belief worker's (8-9 s cold) with ``belief_worker``, or if None
    when this process runs more than one thread. Draws nothing from any trial's generators."""
    import numba

    from cosim.agents import camera, radio, uav
    from cosim.belief import fusion, particles, worker

    particles.compile_kernels(net)
    if belief_worker or (belief_worker is None and numba.get_num_threads() > 1):
        worker.compile_kernels(net)
    uav.compile_kernels()
    camera.compile_kernels()
    radio.compile_kernels()
    fusion.compile_kernels()


class Runner:
    """What trials may share in one process: loaded networks and the one SUMO instance (libsumo allows
    one per process). Sweeps keep one per worker, so a trial's start-up is a SUMO reload, not a start."""

    def __init__(self) -> None:
        self._nets: dict[tuple[str, float], RoadNetwork] = {}
        self.traffic: Traffic | None = None

    def network(self, path: Path) -> RoadNetwork:
        path = Path(path).resolve()
        key = (str(path), path.stat().st_mtime if path.exists() else 0.0)
        net = self._nets.get(key)
        if net is None:
            net = load_network(path)
            self._nets[key] = net
        return net

    def traffic_for(self, net: RoadNetwork, dt: float) -> Traffic:
        if self.traffic is None:
            self.traffic = Traffic(net, dt)
        else:
            self.traffic.net = net
            self.traffic.dt = dt
        return self.traffic

    def close(self) -> None:
        if self.traffic is not None:
            self.traffic.close()
            self.traffic = None

    def __enter__(self) -> "Runner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, sc: Scenario, seed: int, agent_seed: int | None = None, *, observers: Iterable[Observer] = (),
            trial_timeout_s: float | None = None) -> dict[str, Any]:
        """Run one trial on this runner's SUMO and return its summary."""
        with Interruptible(), Simulation(sc, seed, agent_seed, observers, runner=self,
                                         trial_timeout_s=trial_timeout_s) as sim:
            return sim.run()


#: kept for code written against the first API
TrialRunner = Runner


class Simulation:
    """One search trial that can be stepped, looked at and run to its end.

    Parameters
    ----------
    scenario : a :class:`~cosim.config.scenario.Scenario`, a scenario file, or None (the built-in lab grid).
    seed : the world seed (target start and turns, SUMO, background traffic); ``agent_seed`` (cameras,
        filters, radio loss, planners) defaults to it.
    observers : :class:`~cosim.engine.observers.Observer` objects, called in this order.
    runner : a :class:`Runner` to share SUMO and loaded networks with other trials (one is made, and
        closed with the simulation, if not given).
    trial_timeout_s : end the trial as "timeout" after this much wall time from :meth:`reset`.

    ``reset()`` sets the trial up (it is called by the first ``step`` or ``run`` if needed), ``step(ticks)``
    advances it, ``run()`` runs it to its end and returns the summary, ``state`` shows it (read-only
    views, valid until the next step), ``close()`` releases SUMO. libsumo allows one simulation per
    process: a second live ``Simulation`` is an error.
    """

    _live: "Simulation | None" = None  # libsumo is process-global: at most one live trial

    def __init__(self, scenario: Scenario | str | Path | None = None, seed: int = 1, agent_seed: int | None = None,
                 observers: Iterable[Observer] = (), *, runner: Runner | None = None,
                 trial_timeout_s: float | None = None, external_decisions: bool = False):
        self.scenario = sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        for key, v in (("seed", seed), ("agent_seed", agent_seed)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0):
                raise UserError(f"must be a non-negative integer, got {v!r}", key=key)
        self.seed = int(seed)
        self.agent_seed = int(seed if agent_seed is None else agent_seed)
        self.observers: list[Observer] = list(observers)
        self.trial_timeout_s = trial_timeout_s
        self._own_runner = runner is None
        self.runner = runner if runner is not None else Runner()
        self._t_start = time.perf_counter()
        self.net = self.runner.network(scenario_network(sc))
        self._status: str | None = None  # None: not set up; "running"; then a final status
        self._summary: dict[str, Any] | None = None
        self._interrupt: Interruptible | None = None
        self._loop_wall = 0.0
        self._step_t0: float | None = None
        #: decisions from outside (cosim.env): the loop pauses where a UAV needs a path and at camera frames
        self.external = bool(external_decisions)
        self.actions: dict[int, np.ndarray] = {}  # external mode: each deciding UAV's path, set before resuming
        self.pending: dict[int, PlanView] = {}  # external mode: the views of the UAVs that must decide now
        self._gen = None
        self.state = State(self)

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    @property
    def loop_wall_time_s(self) -> float:
        """Wall time spent stepping so far (the loop, without the set-up), s."""
        running = time.perf_counter() - self._step_t0 if self._step_t0 is not None else 0.0
        return self._loop_wall + running

    @property
    def done(self) -> bool:
        """The trial has ended (any final status)."""
        return self._status not in (None, "running")

    @property
    def status(self) -> str | None:
        """None before :meth:`reset`, ``"running"``, then one of :data:`STATUSES`."""
        return self._status

    def close(self) -> None:
        """End the trial (as "interrupted" if it still runs) and release SUMO."""
        if self._status == "running":
            self._finish("interrupted")
        if Simulation._live is self:
            Simulation._live = None
        if self._own_runner:
            self.runner.close()

    def reset(self) -> State:
        """Set the trial up from its seeds: start (or reload) SUMO, insert the target, place the UAVs,
        draw the filters' priors and plan every UAV's first path. Returns :attr:`state`."""
        live = Simulation._live
        if live is not None and live is not self:
            raise LiveSimulationError("another cosim Simulation is live in this process (libsumo runs one "
                                      "simulation per process); close() it first, or run trials one after another")
        if self._status is not None:
            raise RuntimeError("this Simulation was already set up; make a new one for another trial "
                               "(pass runner= to keep SUMO and the network loaded)")
        Simulation._live = self
        self._t_start = time.perf_counter()
        self._status = "running"
        try:
            self._setup()
        except BaseException as exc:
            self._fail(exc)
            raise
        self._t_loop = time.perf_counter()
        self.startup_s = self._t_loop - self._t_start
        return self.state

    def _setup(self) -> None:
        sc, net = self.scenario, self.net
        set_threads()  # COSIM_THREADS, else every core (results do not depend on it)
        compile_kernels(net)
        self.traffic = traffic = self.runner.traffic_for(net, sc.sim.dt)
        U = self.U = sc.agents.count
        self.streams = st = make_streams(self.seed, self.agent_seed, U)
        self.pose = traffic.start(seed=st.sumo_seed, rng=st.target, max_speed_mps=sc.target.max_speed_mps,
                                  background_vehicles=sc.traffic.background_vehicles, max_time_s=sc.sim.max_time_s)
        start = None
        if sc.agents.start is not None:
            start = np.asarray(sc.agents.start, dtype=float)
            check_start_positions(net, start, sc.source)
        a = sc.agents
        self.team = UAVTeam(net, U, speed_mps=a.speed_mps, altitude_m=a.altitude_m,
                            collision_radius_m=a.collision_radius_m, avoidance_step_m=a.avoidance_step_m,
                            climb_rate_mps=a.climb_rate_mps, start_xy=start)
        self.cameras = Cameras(sc.camera.alpha, sc.camera.beta, tuple(sc.camera.fov_deg), st.camera)
        self.comm_radius = sc.comm_radius(net.area_size_m)  # comms.radius_frac: of the search area's size
        p = sc.planner
        self.planners = [make_planner(p.kind, net, alpha=sc.camera.alpha, beta=sc.camera.beta, rng=st.planners[i],
                                      horizon_edges=p.horizon_edges, edge_target=p.edge_target,
                                      collision_cost=p.collision_cost, uav=i, n_uavs=U,
                                      collision_radius_m=a.collision_radius_m, comm_radius_m=self.comm_radius,
                                      scenario=sc, base_dir=sc.base_dir) for i in range(U)]
        self.c_opt = self.planners[0].ctx.c_opt
        self.buildings = self.height_grid = None
        self.hidden_edges = None
        self.visible_now = np.zeros(U)  # visible road under each footprint at the last frame (occlusion), m
        self.canyon = {"visible_m": 0.0, "road_m": 0.0, "frames": 0, "pairs_in_range": 0, "pairs_linked": 0}
        if sc.camera.occlusion or sc.comms.model == "obstacle":
            self._load_buildings(sc, net)
        # the filters (and so fusion) run only when some UAV's planner uses its belief
        self.bank: ParticleBank | None = None
        self.pmf: np.ndarray | None = None
        if any(pl.uses_belief for pl in self.planners):
            f = sc.filter
            self.bank = ParticleBank(net, U, f.particles, max_speed_mps=sc.target.max_speed_mps,
                                     speed_noise_mps=f.speed_noise_mps, refresh_prob=f.refresh_prob,
                                     resample_threshold=f.resample_threshold, rng=st.filters)
            self.pmf = self.bank.histogram()
        m = sc.comms
        self.radio = Radio(U, self.comm_radius, m.loss_prob, st.radio, model=m.model, grid=self.height_grid,
                           params={k: getattr(m, k) for k in ("tx_power_dbm", "ref_loss_db", "path_loss_exponent",
                                                               "wall_loss_db", "metre_loss_db", "rx_threshold_dbm")})
        self.rule: FusionRule = make_fusion_rule(sc.comms.fusion, sc, base_dir=sc.base_dir, file=sc.source)
        if self.bank is not None:
            self.rule.setup(FusionContext(net=net, n_uavs=U, rng=st.fusion, bank=self.bank,
                                          frame_period_s=sc.ticks(sc.camera.rate_hz) * sc.sim.dt, scenario=sc))
        self.fusions = np.zeros(U, dtype=np.int64)
        self.detections = np.zeros(U, dtype=np.int64)
        self.false_positives = np.zeros(U, dtype=np.int64)
        self.localized: float | None = None
        self.captured_by: int | None = None
        self.acquisition: float | None = None
        self.events: list[Event] = []
        self.frame: CameraFrame | None = None
        self.frames: list[CameraFrame] = []  # since the last comms tick, for rules that use them
        self.messages: Messages | None = None
        self.in_footprint = np.zeros(U, dtype=bool)
        # planner.coordinate: the latest plan each UAV received from each team mate (by radio, or made at
        # the same tick by a lower-id UAV in radio range)
        self.coordinate = bool(p.coordinate)
        self.plan_inbox: list[dict[int, TeamPlan]] = [{} for _ in range(U)]
        self._planned_tick = np.full(U, -1, dtype=np.int64)
        # the schedule
        dt = sc.sim.dt
        self.dt = dt
        self.tick = 0
        self.max_ticks = int(round(sc.sim.max_time_s / dt))
        self.cam_period = sc.ticks(sc.camera.rate_hz)
        self.comm_period = sc.ticks(sc.comms.rate_hz)
        self._sim_every = [self.cam_period, self.comm_period, CHECK_TICKS]
        self._every = self._sim_every + [int(q) for o in self.observers for q in o.periods(self)]
        traffic.lookahead_s = min(self._sim_every) * dt
        self._timers = [o for o in self.observers if o.timing]
        self._plan_s = 0.0  # planning wall time so far (timed runs only)
        self._deadline = None if self.trial_timeout_s is None else self._t_start + self.trial_timeout_s
        self._worker = self._belief_worker()
        self._posted_frame = self._posted_comms = None  # what the worker's jobs leave to do once they are done
        for o in self.observers:
            o.on_start(self)
        self._first = self.team.step(0.0)  # the first legs
        if not self.external:  # (decided from outside, they are the env's first decisions)
            timers, self._timers = self._timers, []  # start-up: not in the stage times
            for i in self._first:
                self._plan(int(i))
            self._timers = timers
            self._first = ()

    def _belief_worker(self) -> BeliefWorker | None:
        """The belief worker (:mod:`cosim.belief.worker`): the filters' camera frames and the comms ticks of the
        Hellinger rules on a second thread alongside the loop, when this trial has two threads and a team the
        worker serves (:func:`~cosim.belief.worker.use_worker`), the worker can take the whole comms tick (the
        Hellinger rules by sequential fold or, below eight UAVs, the joint barycentre; the disk radio without
        loss; no plans in the messages), and nothing looks at a belief between events (no observer, stage
        timer or external decider). Otherwise the kernels run on the loop's thread, their rows split over the
        threads. The result is the same either way, bit for bit."""
        if self.bank is None or self.external or self.observers or not use_worker(self.U):
            return None
        rule = type(self.rule)
        if (rule not in (Hellinger, HellingerJoint) or self.coordinate or (rule.joint and self.U >= SHARED_SUMS_MIN_UAVS)
                or self.radio.model != "disk" or self.radio.loss_prob > 0):
            return None  # (a spinning worker beside a comms tick split over the threads slows both)
        return BeliefWorker(self.bank, self.cam_period * self.dt, self.scenario.camera.enabled, rule.joint)

    def _sync(self) -> None:
        """Wait for the belief worker's jobs and do what they left: the frame's pmfs and the localisation
        check, then the comms tick's radio accounting, messages and fusion counts, as the loop does them
        without the worker (all but the fusion's results while the worker still fuses)."""
        w = self._worker
        if w is None or self._posted_frame is None:
            return
        w.wait(1)  # the frame
        t, edge = self._posted_frame
        self._posted_frame = None
        self.pmf = w.hist_pre.copy()
        self._localize(t, edge)
        if self._posted_comms is not None:
            args, self._posted_comms = self._posted_comms, None
            self._comms_tick(*args)

    def _close_worker(self) -> None:
        w = getattr(self, "_worker", None)
        if w is not None:
            self._worker = None
            w.close()

    def _load_buildings(self, sc: Scenario, net: RoadNetwork) -> None:
        """The buildings (``network.buildings``, else the file beside the net) for occlusion and the obstacle
        radio; a network without them is a user error naming the key that needs them."""
        key = "camera.occlusion" if sc.camera.occlusion else "comms.model"
        if sc.network.buildings:
            p = Path(sc.network.buildings)
            if not p.is_absolute() and sc.base_dir:
                p = Path(sc.base_dir) / p
        else:
            p = buildings_path(net.path)
        if not p.is_file():
            how = ("name a buildings file with network.buildings" if sc.network.name is None else
                   "import it again with cosim import-osm (buildings are extracted unless --no-buildings), "
                   "or name a buildings file with network.buildings")
            raise UserError(f"{key} needs buildings, and network {sc.network.name or sc.network.file!r} has none "
                            f"({p} does not exist): {how}", file=sc.source, key=key)
        from cosim.world import buildings as _b

        _b.compile_kernels()
        self.buildings, self.height_grid = buildings_and_grid(p, sc.network.building_height_m, net.bbox)
        self.hidden_edges = self.buildings.hidden_edges(net) if sc.camera.occlusion else None

    # ------------------------------------------------------------- stepping
    def step(self, ticks: int = 1) -> bool:
        """Advance up to ``ticks`` ticks of ``sim.dt`` (fewer if the trial ends); True while it runs."""
        if self._status is None:
            self.reset()
        if self.done:
            return False
        if self.external:
            raise RuntimeError("a Simulation with external decisions is driven by decide(), not step()")
        self._drive(self._advance(min(self.tick + max(1, int(ticks)), self.max_ticks)))  # never pauses here
        return not self.done

    def _drive(self, loop):
        """Run the loop generator to its next pause and return what it yielded, or None once it stops (the
        range is done, or the trial ended: at ``sim.max_time_s`` as censored). Counts the loop's wall time;
        Ctrl-C ends the trial as "interrupted"; any other exception fails it and propagates."""
        self._step_t0 = time.perf_counter()
        try:
            return next(loop)
        except StopIteration:
            pass
        except KeyboardInterrupt:
            self._finish("interrupted")
        except BaseException as exc:
            self._fail(exc)
            raise
        finally:
            self._loop_wall += time.perf_counter() - self._step_t0
            self._step_t0 = None
        if self._status == "running" and self.tick >= self.max_ticks:
            self._finish("censored")
        return None

    def run(self) -> dict[str, Any]:
        """Run the trial to its end and return its summary; a trial that raises (a SUMO error, a planner's
        or fusion rule's exception) ends as "failed" with the error named. Ctrl-C ends it as
        "interrupted" at its next event."""
        try:
            with Interruptible() as self._interrupt:
                if self._status is None:
                    self.reset()
                while self.step(self.max_ticks):
                    pass
        except (UserError, LiveSimulationError):
            raise
        except Exception:  # noqa: BLE001 - recorded in the summary by _fail
            pass
        finally:
            self._interrupt = None
        return self.summary()

    def decide(self) -> tuple[int, ...] | None:
        """External-decision mode (``cosim.env``): run to the next pause and return the UAVs that must choose
        a path now (their views in :attr:`pending`; set :attr:`actions` before the next call), or ``()`` at
        a camera frame, or None when the trial has ended."""
        if self._status is None:
            self.reset()
        if self.done:
            return None
        if self._gen is None:
            self._gen = self._advance(self.max_ticks)
        return self._drive(self._gen)

    def _pause(self, need) -> Iterable[tuple[int, ...]]:
        """External mode: show the deciding UAVs' views and wait for their paths."""
        self.pending = {int(i): self._view(int(i)) for i in need}
        yield tuple(self.pending)

    def _advance(self, end: int):
        """The loop: event to event until tick ``end`` or the trial's end (a generator that pauses only with
        external decisions: where UAVs need a path, and after each camera frame)."""
        team, traffic, dt, every, sim_every = self.team, self.traffic, self.dt, self._every, self._sim_every
        timed = self._stage if self._timers else None
        if self.external and len(self._first):  # the first legs
            yield from self._pause(self._first)
            for i in self._first:
                self._plan(int(i))
            self._first = ()
        while self.tick < end:
            nxt = min(min((self.tick // p + 1) * p for p in every), end)
            n = nxt - self.tick
            if timed:
                t0, planned = time.perf_counter(), self._plan_s
            while self.tick < nxt:  # 1. the UAVs fly; a UAV at a junction plans at that tick
                k, need = team.advance(nxt - self.tick, dt)
                self.tick += k
                if self.external and len(need):
                    yield from self._pause(need)
                for i in need:
                    self._plan(int(i))
            if timed:  # flight without the planning inside it: the stages do not nest
                t0 = timed("flight", t0 + (self._plan_s - planned))
            tick = self.tick
            self.pose = traffic.advance(n, upkeep=any(tick % p == 0 for p in sim_every))  # 2. the target
            if timed:
                timed("sumo", t0)
            captured = tick % self.cam_period == 0 and self._camera_frame()  # 3. cameras and filters
            if tick % self.comm_period == 0:  # 4. radio and fusion (also at the tick of an acquisition)
                self._comms()
            for o in self.observers:  # 5. the observers
                o.on_tick(self)
            if captured:
                self._finish("captured")
                return
            if self.external and tick % self.cam_period == 0:
                yield ()  # a camera frame: an external decider's step ends here too
            if self._interrupt is not None and self._interrupt.requested:
                self._finish("interrupted")
                return
            if tick % CHECK_TICKS == 0 and self._deadline is not None and time.perf_counter() > self._deadline:
                self._finish("timeout")
                return
        self._sync()  # the beliefs are current whenever the loop hands back

    def _stage(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        for o in self._timers:
            o.on_stage(name, now - t0)
        return now

    # --------------------------------------------------------------- stages
    def _kappa(self, known: np.ndarray) -> np.ndarray:
        """Edges within r_c of the UAVs ``known`` to a planning UAV: by radio, or seen within r_c (eq. 38)."""
        if not known.any() or self.team.r_c <= 0:
            return np.zeros(self.net.n_edges, dtype=bool)
        return self.net.edges_near(self.team.xy[known], self.team.r_c)

    def _known(self, i: int) -> np.ndarray:
        xy = self.team.xy
        d = np.hypot(xy[:, 0] - xy[i, 0], xy[:, 1] - xy[i, 1])
        known = d <= max(self.comm_radius, self.team.r_c)
        known[i] = False
        return known

    def _view(self, i: int) -> PlanView:
        """What UAV ``i`` knows now (read-only views; κ, team mates' paths and particles on first access)."""
        team, bank = self.team, self.bank
        known = self._known(i)
        particles = (lambda: None) if bank is None else (lambda: ParticleView(
            readonly(bank.edge[i]), readonly(bank.s[i]), readonly(bank.v[i]), readonly(bank.w[i])))
        return PlanView(uav=i, t=self.tick * self.dt, node=int(team.node[i]), net=self.net, c_opt=self.c_opt,
                        pmf=None if self.pmf is None else readonly(self.pmf[i]), xyz=readonly(team.xyz[i]),
                        yaw=float(team.yaw[i]), team_xyz=readonly(team.xyz), known=readonly(known),
                        kappa=lambda: readonly(self._kappa(known)),
                        team_paths=lambda: {int(j): readonly(np.asarray(team.planned_edges(int(j)), dtype=np.int64))
                                            for j in np.flatnonzero(known)},
                        particles=particles, team_plans=lambda: dict(self.plan_inbox[i]),
                        next_frame_s=(-self.tick % self.cam_period) * self.dt)

    def _team_plan(self, j: int) -> TeamPlan:
        """UAV ``j``'s plan as its message carries it now."""
        team = self.team
        edges = readonly(np.asarray(team.planned_edges(j), dtype=np.int64))
        return TeamPlan(j, self.tick * self.dt, edges, float(team.s[j]) if team.edge[j] >= 0 else 0.0)

    def _plan(self, i: int) -> None:
        self._sync()
        t0 = time.perf_counter() if self._timers else 0.0
        team = self.team
        try:
            if self.external:
                who = "the external decision"
                path = self.actions.pop(i)
                self.pending.pop(i, None)
            else:
                who = f"planner {self.scenario.planner.kind!r}"
                if self.coordinate:  # plans made at this tick by lower-id UAVs in radio range count as received
                    r = self.comm_radius
                    for j in np.flatnonzero(self._planned_tick[:i] == self.tick):
                        if r > 0 and np.hypot(*(team.xy[j] - team.xy[i])) <= r:
                            self.plan_inbox[i][int(j)] = self._team_plan(int(j))
                path = self.planners[i].plan(self._view(i))
            team.set_path(i, path)
            self._planned_tick[i] = self.tick
        except Exception as exc:
            raise ComponentError(f"{who} of UAV {i} at t = {self.tick * self.dt:.2f} s: "
                                 f"{type(exc).__name__}: {exc}") from exc
        if self._timers:
            self._plan_s += self._stage("planning", t0) - t0
        for o in self.observers:
            o.on_plan(self, i)

    def _camera_frame(self) -> bool:
        """Every camera draws z; every filter predicts over the frame and is corrected. True at acquisition."""
        t0 = time.perf_counter() if self._timers else 0.0
        sc, team, cams, t = self.scenario, self.team, self.cameras, self.tick * self.dt
        xyz = team.xyz
        along, across, inside = cams.look(self.pose.x, self.pose.y, xyz, team.yaw)
        if self.hidden_edges is not None:  # camera occlusion: a target in a tunnel or behind a building is unseen
            self._occlude(inside, xyz, along, across)
        if sc.camera.enabled:
            z, *lk = cams.detect(inside)
        else:
            z = np.zeros(self.U, dtype=np.int8)
            lk = cams.factors(z)
        frame_dt = self.cam_period * self.dt
        xy = xyz[:, :2].copy()
        if self._worker is not None:  # the frame runs alongside the loop; self.pmf is current after _sync
            self._sync()
            self._worker.post_frame(lk if sc.camera.enabled else None, xy, team.yaw, along, across, xyz[:, 2])
            self._posted_frame = (t, int(self.pose.edge))
        elif self.bank is not None:
            self.pmf = self.bank.frame(frame_dt, lk if sc.camera.enabled else None, xy, team.yaw, along, across,
                                       xyz[:, 2])
            self._localize(t, int(self.pose.edge))
        self.in_footprint = inside
        self.frame = CameraFrame(t, frozen(z), frozen(xy), frozen(team.yaw.copy()), frozen(along), frozen(across),
                                 frozen(lk[0]), frozen(lk[1]), frozen(xyz[:, 2].copy()))
        if self.rule.uses_frames:
            self.frames.append(self.frame)
        hit = False
        if z.any():
            self.detections += z
            self.false_positives += (z == 1) & ~inside
            for i in np.flatnonzero(z == 1):
                self.events.append(Event(t, "detection" if inside[i] else "false_positive", int(i)))
            hits = np.flatnonzero((z == 1) & inside)
            if hits.size:
                self.captured_by = int(hits[0])
                self.acquisition = t
                self.events.append(Event(t, "acquisition", self.captured_by))
                hit = True
        if self._timers:
            self._stage("filters", t0)
        for o in self.observers:
            o.on_camera(self, self.frame)
        return hit

    def _localize(self, t: float, edge: int) -> None:
        """The first frame at which some UAV's pmf puts half its mass on the target's edge (``localized``)."""
        if self.pmf is not None and self.localized is None and self.pmf[:, edge].max() >= 0.5:
            self.localized = t

    def _occlude(self, inside: np.ndarray, xyz: np.ndarray, along: np.ndarray, across: np.ndarray) -> None:
        """Camera occlusion at a frame: the target counts as inside a footprint only if that camera sees it;
        and the visible road length of every footprint is added up (the summary's ``canyon``)."""
        g, net = self.height_grid, self.net
        hidden = self.hidden_edges[self.pose.edge]
        yaw = self.team.yaw
        al, ac = np.broadcast_to(along, (self.U,)), np.broadcast_to(across, (self.U,))
        for i in range(self.U):
            if inside[i]:
                inside[i] = not hidden and sight_clear(self.pose.x, self.pose.y, xyz[i, 0], xyz[i, 1], xyz[i, 2],
                                                       *g.args())
            vis, tot = visible_road(xyz[i, 0], xyz[i, 1], xyz[i, 2], math.cos(yaw[i]), math.sin(yaw[i]), float(al[i]),
                                    float(ac[i]), self.hidden_edges, net.lut_bbox, net.lut.ptr, net.lut.last,
                                    net.lut.inv_step, net.lut.x, net.lut.y, *g.args())
            self.visible_now[i] = vis
            self.canyon["visible_m"] += vis
            self.canyon["road_m"] += tot
        self.canyon["frames"] += self.U

    def _comms(self) -> None:
        """The radio delivers each UAV's pmf snapshot; the fusion rule updates the receivers' beliefs."""
        frames, self.frames = tuple(self.frames), []  # the camera frames of this comms period
        if self.bank is None:
            return
        xyz = self.team.xyz.copy()
        if self._posted_frame is not None:  # fused by the worker after its frame
            delivered = self.radio.reach(xyz)  # the disk without loss: who hears whom depends on positions only
            if delivered.any():
                self._worker.post_fuse(delivered)
            self._posted_comms = (self.tick * self.dt, xyz, frames, delivered)
            return
        self._sync()
        self._comms_tick(self.tick * self.dt, xyz, frames, None)

    def _comms_tick(self, t: float, xyz: np.ndarray, frames: tuple, posted: np.ndarray | None) -> None:
        """The comms tick at time ``t`` (the team at ``xyz``); ``posted``: the belief worker fused it with
        these deliveries, and its results replace the rule's call."""
        t0 = time.perf_counter() if self._timers else 0.0
        rule = self.rule
        try:
            counts, nbytes = rule.outgoing(self.pmf, frames)
            plans = None
            if self.coordinate:  # each message also carries its sender's plan: 4 bytes per edge id + 8 for s
                plans = [self._team_plan(j) for j in range(self.U)]
                if nbytes is None:
                    nbytes = 8 * np.count_nonzero(self.pmf > 0, axis=1)
                nbytes = np.asarray(nbytes) + np.array([4 * len(q.edges) + 8 for q in plans])
            delivered, payload = self.radio.deliver(xyz, self.pmf, counts, nbytes)
            if self.radio.model == "obstacle":  # link up-time: pairs within the radius whose link holds
                disk = np.triu(in_range(xyz[:, :2], self.comm_radius), 1)
                self.canyon["pairs_in_range"] += int(disk.sum())
                self.canyon["pairs_linked"] += int((disk & (self.radio.margin >= 0)).sum())
            if plans is not None:
                for j, i in zip(*np.nonzero(delivered)):
                    self.plan_inbox[int(i)][int(j)] = plans[int(j)]
            if not delivered.any() and rule.needs_delivery:
                if posted is not None and posted.any():
                    self._worker_fusion(delivered, posted)  # (raises: the worker fused messages never sent)
                return
            msgs = Messages(t, frozen(delivered), frozen(payload), frozen(xyz), frames)
            self.messages = msgs
            if posted is None:
                fused = np.asarray(rule.fuse(self.bank, self.pmf, msgs))
            else:
                fused = self._worker_fusion(delivered, posted)
        except Exception as exc:
            raise ComponentError(f"fusion rule {self.scenario.comms.fusion!r} at t = {t:.2f} s: "
                                 f"{type(exc).__name__}: {exc}") from exc
        # a bool per receiver: it fused every message it got; an integer: the rule counted its own fusions
        self.fusions += delivered.sum(axis=0) * fused if fused.dtype == bool else fused.astype(np.int64)
        if self._timers:
            self._stage("fusion", t0)
        for o in self.observers:
            o.on_comms(self, msgs, fused)

    def _worker_fusion(self, delivered: np.ndarray, posted: np.ndarray) -> np.ndarray:
        """The belief worker's fusion of a comms tick: the pmfs after it, collapsed rows restarted (as
        :meth:`ParticleBank.fuse_inboxes` does), and which receivers got anything."""
        w = self._worker
        w.wait()
        if not np.array_equal(delivered, posted):  # (the disk radio without loss delivers in_range's pairs)
            raise RuntimeError("the radio delivered other messages than the belief worker fused")
        self.pmf = w.hist.copy()
        self.bank.restart_collapsed(self.pmf, w.ok)
        return w.got.copy()

    # ---------------------------------------------------------------- the end
    def _finish(self, status: str) -> None:
        try:
            self._sync()
        finally:
            self._close_worker()
        self._status = status
        self._summary = None
        summary = self.summary()
        for o in self.observers:
            o.on_end(self, summary)

    def _fail(self, exc: BaseException) -> None:
        self._posted_frame = self._posted_comms = None
        self._close_worker()
        self._status = "failed"
        self._error = f"{type(exc).__name__}: {exc}"
        for o in self.observers:
            try:
                o.on_abort(self, exc)
            except Exception:  # noqa: BLE001 - the trial's own error is the one to report
                pass
        self.runner.close()  # SUMO may be in an unknown state: start afresh next time
        if Simulation._live is self:
            Simulation._live = None

    def summary(self) -> dict[str, Any]:
        """The trial's summary (the fields of the README's "Summary JSON"); final once the trial ended."""
        if self._summary is not None:
            return self._summary
        if self._status is None:
            raise RuntimeError("this Simulation has not been set up yet (reset(), step() or run())")
        sc = self.scenario
        if self._status == "failed":
            s = failed_summary(sc, self.seed, self.agent_seed, self._error, time.perf_counter() - self._t_start)
        else:
            wall_loop = self.loop_wall_time_s
            t = self.tick * self.dt if hasattr(self, "tick") else 0.0
            s = outcome(sc, self.seed, self.agent_seed, status=self._status or "running",
                        acquisition=self.acquisition, localized=self.localized, captured_by=self.captured_by,
                        t=t, steps=getattr(self, "tick", 0), reinsertions=int(self.traffic.reinsertions),
                        map_size_m=float(self.net.area_size_m), comm_radius_m=float(self.comm_radius),
                        agents=agent_counters(self),
                        timing={"wall_time_s": time.perf_counter() - self._t_start, "startup_s": self.startup_s
                                if hasattr(self, "startup_s") else None, "loop_wall_time_s": wall_loop,
                                "real_time_factor": (t / wall_loop) if wall_loop > 0 else None})
        if self.scenario.camera.occlusion or self.scenario.comms.model == "obstacle":
            c = getattr(self, "canyon", None) or {}
            s["canyon"] = {
                "visible_road_m_per_frame": c.get("visible_m", 0.0) / max(c.get("frames", 0), 1),
                "road_in_footprint_m_per_frame": c.get("road_m", 0.0) / max(c.get("frames", 0), 1),
                "visible_share": c.get("visible_m", 0.0) / c["road_m"] if c.get("road_m") else None,
                "link_uptime": c["pairs_linked"] / c["pairs_in_range"] if c.get("pairs_in_range") else None}
        s["versions"] = versions()
        s["config"] = sc.to_dict()
        if self.done:
            self._summary = s
        return s
