"""The run loop: one search trial, SUMO and the UAV controller in lockstep on one clock.

Per tick of ``sim.dt`` (the paper's Fig. 2, for every agent at once; ticks between two events that
read the target's pose are run in one SUMO call and one UAV kernel call, which integrates each of
them the same way):

1. SUMO moves the target one step (:mod:`cosim.traffic`).
2. The UAVs fly along their paths (:mod:`cosim.uav`); a UAV that finished an edge gets a new path
   from its planner (:mod:`cosim.planner`), using its latest edge pmf and the collision cost κ of
   the UAVs it knows of (by radio, or seen within ``r_c``).
3. Every camera period: each filter predicts over the elapsed frame time, each camera draws z
   (:mod:`cosim.sensing`), each filter is corrected and resampled when due (:mod:`cosim.filter`).
   A true positive ends the trial (acquisition); false positives do not.
4. Every comms period: UAVs in radio range exchange pmf snapshots and fuse (:mod:`cosim.comms`,
   :mod:`cosim.fusion`, eq. 27-28).
5. The recorder, if any, logs on its own periods (:mod:`cosim.viz`); it only reads state.

Seeds: ``seed`` (the world: target start and turns, SUMO's ``--seed``, background traffic) and
``agent_seed`` (cameras, filters, radio loss, planners), each expanded with
``numpy.random.SeedSequence`` into one generator per component, always in the same order. The
recorder draws nothing, so it cannot change a run.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim import __version__
from cosim.agents.radio import Radio
from cosim.common.errors import UserError
from cosim.belief.particles import ParticleBank
from cosim.belief.fusion import disagreement, entropy, fuse_inboxes
from cosim.world.network import RoadNetwork, load_network
from cosim.config.scenario import Scenario, check_sandbox, load_scenario
from cosim.agents.camera import Cameras, footprint_corners, footprint_half_sizes, footprints_contain
from cosim.world.traffic import Traffic, sumo_version
from cosim.agents.uav import UAVTeam

STATUSES = ("captured", "censored", "interrupted", "failed", "timeout")
PROGRESS_TICKS = 1024  # ticks between progress reports and trial-timeout checks


class _Interrupt:
    """Ctrl-C during a trial, made cooperative.

    While a trial runs in the main thread with Python's default SIGINT handler, a first SIGINT only
    sets ``requested`` and the loop ends the trial as "interrupted" at its next event (within 5 ticks
    by default; at the first event if it came while the network loaded or the trial was set up); a
    second one raises KeyboardInterrupt at once. An exception raised asynchronously inside a compiled
    kernel's argument handling (numba unboxing a Generator runs Python code) can crash the process;
    a flag cannot."""

    def __init__(self) -> None:
        self.requested = False
        self._prev = None

    def _handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> "_Interrupt":
        import threading

        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._prev = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self._prev is not None:
            signal.signal(signal.SIGINT, self._prev)
            self._prev = None


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"cosim": __version__, "sumo": sumo_version(), "numpy": np.__version__}
    try:
        out["rerun-sdk"] = version("rerun-sdk")
    except PackageNotFoundError:  # pragma: no cover
        out["rerun-sdk"] = "not installed"
    return out


@dataclass
class Streams:
    """The trial's random generators, one per component."""

    target: np.random.Generator
    sumo_seed: int
    camera: np.random.Generator
    filter: np.random.Generator
    radio: np.random.Generator
    planners: list[np.random.Generator]


def make_streams(seed: int, agent_seed: int, n_uavs: int) -> Streams:
    world = np.random.SeedSequence(int(seed)).spawn(2)
    agents = np.random.SeedSequence(int(agent_seed)).spawn(4)
    return Streams(
        target=np.random.default_rng(world[0]),
        sumo_seed=int(world[1].generate_state(1)[0] % (2**31 - 1)),
        camera=np.random.default_rng(agents[0]),
        filter=np.random.default_rng(agents[1]),
        radio=np.random.default_rng(agents[2]),
        planners=[np.random.default_rng(s) for s in agents[3].spawn(n_uavs)],
    )


class _Progress:
    """A short progress line on stderr (rewritten in place on a terminal)."""

    def __init__(self, enabled: bool, max_time_s: float):
        self.enabled = enabled
        self.max_time_s = max_time_s
        self.tty = sys.stderr.isatty()
        self.last = time.perf_counter()
        self.period = 0.5 if self.tty else 10.0

    def update(self, t: float, steps: int, wall: float) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < self.period:
            return
        self.last = now
        rtf = t / wall if wall > 0 else 0.0
        msg = f"  sim {t:7.1f} / {self.max_time_s:g} s  steps {steps}  {rtf:,.0f}x real time"
        print(("\r" + msg) if self.tty else msg, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def done(self) -> None:
        if self.enabled and self.tty:
            print("\r" + " " * 70 + "\r", end="", file=sys.stderr, flush=True)


def check_start_positions(net: RoadNetwork, start: np.ndarray, source: str | None = None) -> None:
    """A listed start position must lie over the map: within its bounding box grown by 10 % of its size."""
    x0, y0, x1, y1 = net.bbox
    m = 0.1 * net.size_m
    for i, (x, y) in enumerate(start):
        if not (x0 - m <= x <= x1 + m and y0 - m <= y <= y1 + m):
            raise UserError(f"position {i} ({x:g}, {y:g}) is off the network (its map spans x {x0:.0f}..{x1:.0f} m, "
                            f"y {y0:.0f}..{y1:.0f} m)", file=source, key="agents.start")


class TrialRunner:
    """Runs trials; keeps loaded networks and one SUMO instance for reuse (one runner per process)."""

    def __init__(self) -> None:
        self._nets: dict[tuple[str, float], RoadNetwork] = {}
        self._traffic: Traffic | None = None

    def network(self, path: Path) -> RoadNetwork:
        path = Path(path).resolve()
        key = (str(path), path.stat().st_mtime if path.exists() else 0.0)
        net = self._nets.get(key)
        if net is None:
            net = load_network(path)
            self._nets[key] = net
        return net

    def close(self) -> None:
        if self._traffic is not None:
            self._traffic.close()
            self._traffic = None

    def __enter__(self) -> "TrialRunner":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ run
    def run(self, sc: Scenario, seed: int, agent_seed: int | None = None, *, rrd: str | None = None,
            spawn: bool = False, progress: bool = False, trial_timeout_s: float | None = None) -> dict[str, Any]:
        """Run one trial and return its summary (see the README for the fields)."""
        with _Interrupt() as interrupt:  # from here on a Ctrl-C ends the trial at its first event
            return self._run(interrupt, sc, seed, agent_seed, rrd=rrd, spawn=spawn, progress=progress,
                             trial_timeout_s=trial_timeout_s)

    def _run(self, interrupt, sc, seed, agent_seed, *, rrd, spawn, progress, trial_timeout_s) -> dict[str, Any]:
        agent_seed = int(seed if agent_seed is None else agent_seed)
        t_start = time.perf_counter()
        summary: dict[str, Any] = {
            "scenario": sc.source or sc.name, "name": sc.name, "seed": int(seed), "agent_seed": agent_seed,
            "status": "failed", "captured": False, "acquisition_time_s": None, "localized_time_s": None,
            "captured_by": None, "sim_time_s": 0.0, "steps": 0, "error": None,
        }
        net = self.network(sc.network_file())
        if self._traffic is None:
            self._traffic = Traffic(net, sc.sim.dt)
        else:
            self._traffic.net = net
            self._traffic.dt = sc.sim.dt
        try:
            result = _Trial(sc, net, self._traffic, int(seed), agent_seed, rrd=rrd, spawn=spawn,
                            progress=progress, trial_timeout_s=trial_timeout_s, t_start=t_start).run(interrupt)
            summary.update(result)
        except UserError:
            raise
        except Exception as exc:  # a SUMO error or a bug inside one trial fails that trial only
            summary["status"] = "failed"
            summary["error"] = f"{type(exc).__name__}: {exc}"
            # SUMO may be in an unknown state: start afresh next time
            self.close()
            summary.setdefault("timing", {"wall_time_s": time.perf_counter() - t_start,
                                          "startup_s": None, "real_time_factor": None})
            summary.setdefault("agents", [])
        summary["versions"] = versions()
        summary["config"] = sc.to_dict()
        return summary


def run_trial(sc: Scenario, seed: int, agent_seed: int | None = None, **kw) -> dict[str, Any]:
    """Run one trial with a fresh :class:`TrialRunner` (closes SUMO afterwards)."""
    with TrialRunner() as runner:
        return runner.run(sc, seed, agent_seed, **kw)


class _Trial:
    """State of one running trial (built by :class:`TrialRunner`)."""

    def __init__(self, sc: Scenario, net: RoadNetwork, traffic: Traffic, seed: int, agent_seed: int, *,
                 rrd, spawn, progress, trial_timeout_s, t_start):
        self.sc = sc
        self.net = net
        self.traffic = traffic
        self.seed = seed
        self.agent_seed = agent_seed
        self.rrd = rrd
        self.spawn = spawn
        self.progress = _Progress(progress, sc.sim.max_time_s)
        self.trial_timeout_s = trial_timeout_s
        self.t_start = t_start

    def _setup(self) -> None:
        from cosim.belief import particles as filter_mod
        from cosim.belief import fusion as fusion_mod
        from cosim.agents import camera as sensing_mod
        from cosim.agents import uav as uav_mod

        filter_mod.compile_kernels(self.net)  # JIT (first run after install) counts as start-up, not loop time
        uav_mod.compile_kernels()
        sensing_mod.compile_kernels()
        fusion_mod.compile_kernels()
        sc, net = self.sc, self.net
        U = sc.agents.count
        self.U = U
        self.streams = st = make_streams(self.seed, self.agent_seed, U)
        self.pose = self.traffic.start(seed=st.sumo_seed, rng=st.target, max_speed_mps=sc.target.max_speed_mps,
                                       background_vehicles=sc.traffic.background_vehicles,
                                       max_time_s=sc.sim.max_time_s)
        start = None
        if sc.agents.start is not None:
            start = np.asarray(sc.agents.start, dtype=float)
            check_start_positions(net, start, sc.source)
        self.team = UAVTeam(net, U, speed_mps=sc.agents.speed_mps, altitude_m=sc.agents.altitude_m,
                            collision_radius_m=sc.agents.collision_radius_m,
                            avoidance_step_m=sc.agents.avoidance_step_m, climb_rate_mps=sc.agents.climb_rate_mps,
                            start_xy=start)
        self.cameras = Cameras(sc.camera.alpha, sc.camera.beta, tuple(sc.camera.fov_deg), st.camera)
        self.informed = sc.planner.kind == "mi"
        self.bank = None
        if self.informed:
            self.bank = ParticleBank(net, U, sc.filter.particles, max_speed_mps=sc.target.max_speed_mps,
                                     speed_noise_mps=sc.filter.speed_noise_mps, refresh_prob=sc.filter.refresh_prob,
                                     resample_threshold=sc.filter.resample_threshold, rng=st.filter)
            self.pmf = self.bank.histogram()
        else:
            self.pmf = None
        self.comm_radius = sc.comm_radius(net.size_m)
        self.radio = Radio(U, self.comm_radius, sc.comms.loss_prob, st.radio)
        from cosim.planning.mi import make_planner

        self.planners = [make_planner(sc.planner.kind, net, horizon_edges=sc.planner.horizon_edges,
                                      edge_target=sc.planner.edge_target, collision_cost=sc.planner.collision_cost,
                                      alpha=sc.camera.alpha, beta=sc.camera.beta, rng=st.planners[i])
                         for i in range(U)]
        self.fusions = np.zeros(U, dtype=np.int64)
        self._partners_logged: dict[int, tuple[int, ...]] = {}
        self.detections = np.zeros(U, dtype=np.int64)
        self.false_positives = np.zeros(U, dtype=np.int64)
        if self.rrd or self.spawn:
            from cosim.viz.recorder import Recorder

            self.recorder = Recorder(net, n_uavs=U, rrd_path=self.rrd, spawn=self.spawn,
                                     recording_id=f"{sc.name}-{self.seed}-{self.agent_seed}",
                                     particle_subsample=sc.viz.particle_subsample,
                                     uav_altitude_m=sc.agents.altitude_m)
            self.recorder.log_map()

    # ------------------------------------------------------------- helpers
    def _kappa(self, i: int) -> np.ndarray:
        """Edges within r_c of the UAVs that UAV i knows of: by radio, or seen within r_c (eq. 38)."""
        xy = self.team.xy
        d = np.hypot(xy[:, 0] - xy[i, 0], xy[:, 1] - xy[i, 1])
        known = (d <= max(self.comm_radius, self.team.r_c))
        known[i] = False
        if not known.any() or self.team.r_c <= 0:
            return np.zeros(self.net.n_edges, dtype=bool)
        return self.net.edges_near(xy[known], self.team.r_c)

    def _plan(self, i: int, t: float) -> None:
        pmf = None if self.pmf is None else self.pmf[i]
        path = self.planners[i].plan(int(self.team.node[i]), pmf, self._kappa(i))
        self.team.set_path(i, path)
        if self.recorder is not None:
            self.recorder.log_paths(t, i, self.team.planned_edges(i))

    def _camera_frame(self, t: float, frame_dt: float) -> bool:
        sc, team, cams = self.sc, self.team, self.cameras
        xyz = team.xyz
        along, across = footprint_half_sizes(xyz[:, 2], cams.fov_deg)
        inside_t = footprints_contain(self.pose.x, self.pose.y, xyz, team.yaw, along, across)
        z = cams.observe(inside_t) if sc.camera.enabled else np.zeros(self.U, dtype=np.int8)
        if self.bank is not None:
            self.pmf = self.bank.frame(frame_dt, z, xyz[:, :2], team.yaw, along, across, cams.alpha, cams.beta) \
                if sc.camera.enabled else self.bank.frame(frame_dt)
        if self.pmf is not None and self.localized is None:
            if self.pmf[:, self.pose.edge].max() >= 0.5:
                self.localized = t
        if not z.any():
            return False
        self.detections += z
        self.false_positives += (z == 1) & ~inside_t
        if self.recorder is not None:
            for i in np.flatnonzero(z == 1):
                kind = "true positive" if inside_t[i] else "false positive"
                self.recorder.log_event(t, f"UAV {i}: detection ({kind})", "WARN" if inside_t[i] else "INFO")
        hit = np.flatnonzero((z == 1) & inside_t)
        if hit.size:
            self.captured_by = int(hit[0])
            return True
        return False

    def _comms(self, t: float) -> None:
        if self.bank is None:
            return
        delivered, payload = self.radio.deliver(self.team.xyz, self.pmf)
        if not delivered.any():
            return
        # "sequential": eq. 27 with each message in sender-id order; "joint": one n-way barycentre
        fused, got = fuse_inboxes(self.pmf, payload, delivered, joint=self.sc.comms.fusion == "joint")
        self.bank.apply_pmfs(fused, got, self.pmf)  # eq. 28 for every receiver; pmf rows become the new histograms
        self.fusions += delivered.sum(axis=0)
        if self.recorder is not None:
            for i in np.flatnonzero(got):
                partners = tuple(np.flatnonzero(delivered[:, i]).tolist())
                if partners != self._partners_logged.get(i):  # log when the set of partners changes
                    self._partners_logged[i] = partners
                    self.recorder.log_event(t, f"UAV {i}: fusing with UAV {', '.join(map(str, partners))}")

    def _log(self, tick: int, t: float, periods: dict[str, int]) -> None:
        rec, team = self.recorder, self.team
        if tick % periods["tick"] == 0:
            corners = footprint_corners(team.xy, team.yaw, team.xyz[:, 2], self.cameras.fov_deg)
            links = self.radio.links(team.xy)
            rec.log_tick(t, target_xy=np.array([self.pose.x, self.pose.y]), target_heading=self.pose.heading,
                         uav_xyz=team.xyz.copy(), footprints=corners, links=links)
        if self.bank is not None and tick % periods["particles"] == 0:
            # only the logged subsample is located (the recorder would pick the same particles)
            from cosim.viz.recorder import subsample_indices

            bank = self.bank
            idx = subsample_indices(bank.N, rec.particle_subsample)
            pos = self.net.positions(bank.edge[:, idx], bank.s[:, idx])
            for i in range(self.U):
                rec.log_particles(t, i, pos[i], bank.w[i, idx])
        if self.pmf is not None and tick % periods["pmf"] == 0:
            for i in range(self.U):
                rec.log_pmf(t, i, self.pmf[i])
            rec.log_scalars(t, entropy=entropy(self.pmf), true_edge_mass=self.pmf[:, self.pose.edge].copy(),
                            disagreement=disagreement(self.pmf))

    # ----------------------------------------------------------------- run
    def run(self, interrupt: "_Interrupt") -> dict[str, Any]:
        self.recorder = None
        try:
            self._setup()
            # plan the first legs
            for i in self.team.step(0.0):
                self._plan(int(i), 0.0)
        except BaseException:
            if self.recorder is not None:  # a failed start leaves no recording that looks whole
                self.recorder.abort()
            raise
        sc, team = self.sc, self.team
        dt = sc.sim.dt
        cam_period = sc.ticks(sc.camera.rate_hz)
        comm_period = sc.ticks(sc.comms.rate_hz)
        periods = {"tick": sc.ticks(sc.viz.tick_rate_hz), "particles": sc.ticks(sc.viz.particle_rate_hz),
                   "pmf": sc.ticks(sc.viz.pmf_rate_hz)}
        max_ticks = int(round(sc.sim.max_time_s / dt))
        self.localized = None
        self.captured_by = None
        status = "censored"
        acquisition = None
        t_loop = time.perf_counter()
        startup_s = t_loop - self.t_start
        tick = 0
        t = 0.0
        deadline = None if self.trial_timeout_s is None else self.t_start + self.trial_timeout_s
        # Between two events (camera frame, comms, logging, progress check) nothing reads the target's
        # pose, so SUMO runs the whole stretch in one call and the UAVs in one kernel call per plan
        # request; every tick is still integrated, and planning happens at the tick it is due.
        # The recorder's extra looks at the target (upkeep=False) cannot change the run.
        sim_every = [cam_period, comm_period, PROGRESS_TICKS]
        every = sim_every + (list(periods.values()) if self.recorder is not None else [])
        self.traffic.lookahead_s = min(sim_every) * dt
        try:
            while tick < max_ticks:
                nxt = min(min((tick // p + 1) * p for p in every), max_ticks)
                n = nxt - tick
                while tick < nxt:
                    k, need = team.advance(nxt - tick, dt)
                    tick += k
                    for i in need:
                        self._plan(int(i), tick * dt)
                t = tick * dt
                self.pose = self.traffic.advance(n, upkeep=any(tick % p == 0 for p in sim_every))
                if tick % cam_period == 0:
                    if self._camera_frame(t, cam_period * dt):
                        status = "captured"
                        acquisition = t
                if tick % comm_period == 0:
                    self._comms(t)
                if self.recorder is not None:
                    self._log(tick, t, periods)
                if status == "captured":
                    break
                if interrupt.requested:
                    status = "interrupted"
                    break
                if tick % PROGRESS_TICKS == 0:
                    now = time.perf_counter()
                    self.progress.update(t, tick, now - t_loop)
                    if deadline is not None and now > deadline:
                        status = "timeout"
                        break
        except KeyboardInterrupt:
            status = "interrupted"
        except BaseException:
            # a failed trial leaves no recording that looks whole
            self.progress.done()
            if self.recorder is not None:
                self.recorder.abort()
            raise
        self.progress.done()
        if self.recorder is not None:
            if status == "captured":
                self.recorder.log_event(t, f"acquisition by UAV {self.captured_by} at {t:.2f} s", "WARN")
            self.recorder.close()
        wall_loop = time.perf_counter() - t_loop
        agents = [{"id": i, "distance_m": float(team.distance_m[i]), "messages_sent": int(self.radio.messages_sent[i]),
                   "bytes_sent": int(self.radio.bytes_sent[i]), "fusions": int(self.fusions[i]),
                   "detections": int(self.detections[i]), "false_positives": int(self.false_positives[i]),
                   "resamples": int(self.bank.resamples[i]) if self.bank is not None else 0,
                   "filter_collapses": int(self.bank.collapses[i]) if self.bank is not None else 0}
                  for i in range(self.U)]
        return {
            "status": status, "captured": status == "captured", "acquisition_time_s": acquisition,
            "localized_time_s": self.localized, "captured_by": self.captured_by,
            "sim_time_s": t, "steps": tick, "target_reinsertions": int(self.traffic.reinsertions),
            "map_size_m": float(self.net.size_m), "comm_radius_m": float(self.comm_radius),
            "agents": agents,
            "timing": {"wall_time_s": time.perf_counter() - self.t_start, "startup_s": startup_s,
                       "loop_wall_time_s": wall_loop,
                       "real_time_factor": (t / wall_loop) if wall_loop > 0 else None},
        }


# ---------------------------------------------------------------------- CLI
def format_result(s: dict[str, Any]) -> str:
    tm = s.get("timing") or {}
    rtf = tm.get("real_time_factor")
    if s["status"] == "captured":
        head = f"Captured: UAV {s['captured_by']} acquired the target at {s['acquisition_time_s']:.2f} s"
    elif s["status"] == "censored":
        head = f"Not captured within {s['sim_time_s']:.0f} s (censored)"
    elif s["status"] == "failed":
        head = f"Trial failed: {s.get('error')}"
    else:
        head = f"Trial {s['status']} at {s['sim_time_s']:.2f} s"
    loc = s.get("localized_time_s")
    loc_txt = f"first localized (>= 0.5 of a filter's mass on the target's edge) at {loc:.2f} s; " if loc is not None \
        else "never localized; "
    wall = tm.get("wall_time_s") or 0.0
    rtf_txt = f"{rtf:,.0f}x real time" if rtf else "n/a"
    net = (s.get("config") or {}).get("network") or {}
    net_name = net.get("name") or Path(net.get("file") or "?").name
    return (f"{head} ({s['scenario']} on {net_name}, seed {s['seed']}, agent seed {s['agent_seed']}). {loc_txt}"
            f"{s['steps']} steps of simulated time {s['sim_time_s']:.2f} s in {wall:.2f} s wall "
            f"(start-up {tm.get('startup_s') or 0.0:.2f} s, {rtf_txt}).")


def main_run(args) -> int:
    import json

    from cosim.common.atomic import prepare_parent, write_text

    sc = load_scenario(args.scenario, args.overrides)
    if getattr(args, "sandbox", False):
        check_sandbox(sc)
    if args.summary:
        prepare_parent(args.summary, key="--summary")
    if args.rrd:
        prepare_parent(args.rrd, key="--rrd")
    net_file = sc.network_file()
    if not args.quiet:
        print(f"cosim run: {sc.name} on {net_file.name}, {sc.agents.count} UAVs, planner {sc.planner.kind}, "
              f"seed {args.seed}", file=sys.stderr)
    # SIGINT ends the trial as "interrupted" (cooperatively inside the loop, see _Interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    summary = run_trial(sc, args.seed, args.agent_seed, rrd=args.rrd, spawn=args.spawn,
                        progress=not args.quiet, trial_timeout_s=args.trial_timeout)
    if args.summary:
        write_text(args.summary, json.dumps(summary, indent=2, allow_nan=False) + "\n", key="--summary")
    print(format_result(summary))
    return 0 if summary["status"] in ("captured", "censored") else 1
