"""Traffic: SUMO (through libsumo) drives the target car, and optional background traffic.

The target follows the paper's model (§5.1): at every junction it takes one of the allowed next
edges uniformly at random, forever. SUMO has no such mode, so we choose the next edge ourselves with
the trial's world generator as soon as the car enters an edge (SUMO then sees the turn coming and
slows for it) and extend its route with ``vehicle.setRoute([current, next])``. Internal ``:junction``
edges are skipped; while the car crosses a junction its *true edge* is the last normal edge.

libsumo runs one simulation per process and a second ``start()`` silently reloads the running one;
:class:`Traffic` makes that explicit (a second live instance raises) and closes SUMO on exit. The
first start of a process costs a few hundred milliseconds; :meth:`Traffic.reset` reloads SUMO with
``simulation.load`` for the next trial, which is much cheaper (sweeps reuse it).

Only this module imports libsumo.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import traci.constants as tc  # variable ids only (ships with libsumo)

from cosim.common.errors import UserError
from cosim.world.network import RoadNetwork

log = logging.getLogger(__name__)

TARGET_ID = "target"
ROUTE_AHEAD = 2  # junction choices kept ahead of the car (at least)
LOOKAHEAD_MARGIN_M = 5.0  # route kept beyond the farthest point the car can reach before the next pose read
TARGET_TYPE = "target_t"
_VAR_ROAD, _VAR_POS, _VAR_ANGLE = tc.VAR_ROAD_ID, tc.VAR_POSITION, tc.VAR_ANGLE
_VAR_SPEED, _VAR_LANE, _VAR_LANEPOS = tc.VAR_SPEED, tc.VAR_LANE_ID, tc.VAR_LANEPOSITION
_VAR_ROUTE_INDEX = tc.VAR_ROUTE_INDEX


def _import_libsumo():
    """Import libsumo, turning its pyarrow version notice (printed on stdout) into a debug log line.

    libsumo prints a warning when the installed pyarrow (pulled by rerun-sdk) differs from the one it
    was built with; we use none of SUMO's Arrow/Parquet outputs, so it is harmless (see README).
    """
    if "libsumo" in sys.modules:
        return sys.modules["libsumo"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        import libsumo  # noqa: PLC0415
    if buf.getvalue().strip():
        log.debug("libsumo: %s", buf.getvalue().strip())
    return libsumo


def sumo_version() -> str:
    try:
        from importlib.metadata import version

        return version("eclipse-sumo")
    except Exception:  # pragma: no cover - metadata missing
        return "unknown"


@dataclass
class TargetPose:
    """Where the target is: ground point, heading (rad, counter-clockwise from +x), true edge, s."""

    x: float
    y: float
    heading: float
    edge: int  # index into the RoadNetwork; last normal edge while on a junction
    s: float  # metres along our polyline of ``edge``
    speed: float
    on_junction: bool


class Traffic:
    """One SUMO simulation with the target car (context manager).

    Parameters
    ----------
    net : the road network (its ``path`` is the SUMO net file).
    dt : SUMO step length, seconds (``sim.dt``).
    """

    _live: "Traffic | None" = None  # libsumo is process-global: at most one live instance

    def __init__(self, net: RoadNetwork, dt: float):
        self.net = net
        self.dt = float(dt)
        self._libsumo = None
        self._route_counter = 0
        self._last_edge = -1
        self.reinsertions = 0
        self.turns = 0
        self.edge_sequence: list[int] = []  # normal edges entered by the target, in order (kept short)
        self.keep_sequence = False
        self._trips_dir: str | None = None
        self._rng: np.random.Generator | None = None
        self._max_speed = 0.0
        self._lane_len: dict[str, float] = {}
        self._route: list[int] = []  # the target's route in SUMO (edge indices), from its insertion on
        self._route_pos = 0  # route index at the last pose read (SUMO's: the normal edge the car is on or last was on)
        self._last_pose: TargetPose | None = None
        self._pending_reinsert = False
        self._sumo_time = 0.0  # SUMO's clock (s), kept here to save a query per step
        self._since_upkeep = 0  # steps since the last route upkeep
        self._sumo_dt = float(dt)
        self.lookahead_s = 0.25  # longest stretch between pose reads that the route ahead must cover

    # ------------------------------------------------------------ lifecycle
    def _args(self, seed: int, background: int, max_time_s: float) -> list[str]:
        args = ["-n", str(self.net.path), "--step-length", f"{self.dt:.6g}", "--time-to-teleport", "-1",
                "--seed", str(int(seed)), "--no-step-log", "true", "--no-warnings", "true",
                "--duration-log.disable", "true", "--begin", "0",
                "--collision.action", "warn", "--device.rerouting.probability", "0"]
        if background > 0:
            args += ["-r", self._make_trips(seed, background, max_time_s)]
        return args

    def _make_trips(self, seed: int, count: int, max_time_s: float) -> str:
        """Background traffic from SUMO's own randomTrips.py; about ``count`` cars on the road at once."""
        import sumo

        script = Path(sumo.SUMO_HOME) / "tools" / "randomTrips.py"
        if not script.exists():
            raise UserError(f"SUMO's randomTrips.py not found at {script}", key="traffic.background_vehicles")
        # a car drives about half the map diagonal at ~8 m/s; Little's law: N = rate * duration
        trip_s = max(10.0, 0.5 * self.net.size_m / 8.0)
        period = trip_s / count
        work = tempfile.mkdtemp(prefix="cosim-trips-")  # randomTrips/duarouter write several files
        trips = os.path.join(work, "trips.xml")
        routes = os.path.join(work, "routes.rou.xml")
        cmd = [sys.executable, str(script), "-n", str(self.net.path), "-o", trips, "-r", routes,
               "--seed", str(int(seed)), "-b", "0", "-e", f"{max_time_s:g}", "--period", f"{period:.6g}",
               "--fringe-factor", "1", "--vclass", "passenger", "--validate", "--min-distance", "50",
               "--prefix", "bg"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=work)
            if proc.returncode != 0 or not os.path.exists(routes):
                raise RuntimeError(f"randomTrips.py failed: {proc.stderr.strip()[-400:]}")
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)
            raise
        self._remove_trips()
        self._trips_dir = work
        return routes

    def _remove_trips(self) -> None:
        if self._trips_dir:
            shutil.rmtree(self._trips_dir, ignore_errors=True)
            self._trips_dir = None

    def start(self, *, seed: int, rng: np.random.Generator, max_speed_mps: float,
              background_vehicles: int = 0, max_time_s: float = 3600.0) -> TargetPose:
        """Start (or, if this instance already runs, reload) SUMO and insert the target."""
        if Traffic._live is not None and Traffic._live is not self:
            raise RuntimeError("a SUMO simulation is already running in this process (libsumo allows one); "
                               "close it first or reuse it with Traffic.reset()")
        libsumo = _import_libsumo()
        self._lane_len = {}
        args = self._args(seed, background_vehicles, max_time_s)
        if self._libsumo is None:
            libsumo.start(["sumo"] + args)
            self._libsumo = libsumo
            Traffic._live = self
        else:
            libsumo.load(args)
        return self._insert_target(rng, max_speed_mps)

    reset = start  # a running instance reloads SUMO (libsumo ``load``) instead of starting a new one

    def close(self) -> None:
        if self._libsumo is not None:
            with contextlib.suppress(Exception):
                self._libsumo.close()
            self._libsumo = None
        if Traffic._live is self:
            Traffic._live = None
        self._remove_trips()

    def __enter__(self) -> "Traffic":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -------------------------------------------------------------- target
    def _insert_target(self, rng: np.random.Generator, max_speed_mps: float) -> TargetPose:
        ls = self._libsumo
        self._rng = rng
        self._max_speed = float(max_speed_mps)
        self._last_edge = -1
        self.reinsertions = 0
        self.turns = 0
        self.edge_sequence = []
        self._since_upkeep = 0
        if TARGET_TYPE not in ls.vehicletype.getIDList():
            ls.vehicletype.copy("DEFAULT_VEHTYPE", TARGET_TYPE)
        ls.vehicletype.setMaxSpeed(TARGET_TYPE, self._max_speed)
        ls.vehicletype.setSpeedFactor(TARGET_TYPE, 1.0)
        ls.vehicletype.setParameter(TARGET_TYPE, "speedDev", "0")
        ls.vehicletype.setColor(TARGET_TYPE, (255, 0, 0, 255))
        # start: an edge of the search area drawn in proportion to its length, a point uniformly along it
        p = self.net.area_length / self.net.area_length.sum()
        e = int(rng.choice(self.net.n_edges, p=p))
        frac = float(rng.uniform(0.1, 0.9))
        self._add_target(e, frac)
        ls.simulationStep()  # SUMO inserts the target: SUMO's clock runs one step ahead of the trial's
        self._sumo_dt = float(ls.simulation.getDeltaT())
        self._sumo_time = float(ls.simulation.getTime())
        pose = self.pose()
        if pose is None:
            raise RuntimeError(f"SUMO did not insert the target on edge {self.net.edge_ids[e]}")
        self._last_pose = pose
        self._pending_reinsert = False
        return pose

    def _add_target(self, e: int, frac: float) -> None:
        ls = self._libsumo
        eid = self.net.edge_ids[e]
        lane_len = ls.lane.getLength(f"{eid}_0")
        self._route_counter += 1
        rid = f"target_route_{self._route_counter}"
        ls.route.add(rid, [eid])
        ls.vehicle.add(TARGET_ID, rid, typeID=TARGET_TYPE, depart="now", departLane="best",
                       departPos=f"{frac * lane_len:.3f}", departSpeed="0")
        # one call per step reads everything the pose needs
        ls.vehicle.subscribe(TARGET_ID, [_VAR_ROAD, _VAR_POS, _VAR_ANGLE, _VAR_SPEED, _VAR_LANE, _VAR_LANEPOS,
                                         _VAR_ROUTE_INDEX])
        self._last_edge = -1
        self._route = [e]
        self._route_pos = -1  # the first read enters edge e

    def _reinsert(self) -> None:
        """The target vanished from SUMO (arrived, teleported, collided): put it back where it was.

        SUMO inserts it at its next step; until then the last pose stands.
        """
        self.reinsertions += 1
        e = self._last_edge if self._last_edge >= 0 else 0
        self._add_target(e, 0.5)

    def step(self) -> TargetPose:
        """Advance SUMO one ``dt`` and return the target's pose (reinserting a vanished target)."""
        return self.advance(1)

    def advance(self, n_steps: int, upkeep: bool = True) -> TargetPose:
        """Advance SUMO ``n_steps`` steps of ``dt`` in one libsumo call and return the target's pose then.

        SUMO still integrates every ``dt`` step (``simulationStep(t)`` runs them all); only the pose
        read, the route upkeep and the Python round trip happen once per call. With ``upkeep=False``
        the pose is only read (an observer's look: the route, the turns drawn and a vanished target's
        reinsertion wait for the next upkeep), so extra reads cannot change the run. The steps
        between two upkeeps must stay within :attr:`lookahead_s`, the time the route ahead is sized
        for.
        """
        ls = self._libsumo
        n = int(n_steps)
        if n < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        self._since_upkeep += n
        if upkeep:
            if self._since_upkeep * self.dt > self.lookahead_s + 1e-9:
                raise ValueError(f"{self._since_upkeep} steps of {self.dt:g} s between route upkeeps exceed the "
                                 f"route lookahead of {self.lookahead_s:g} s")
            self._since_upkeep = 0
        try:
            if n == 1:
                ls.simulationStep()
            else:  # half a step short of the n-th step's end: exactly n steps whatever the rounding
                ls.simulationStep(self._sumo_time + (n - 0.5) * self._sumo_dt)
        except ls.TraCIException:
            # the subscription of a vehicle SUMO removed fails the step's update; anything else is an error
            if TARGET_ID in ls.vehicle.getIDList():
                raise
        self._sumo_time += n * self._sumo_dt
        pose = self.pose(upkeep)
        if pose is None:
            if not upkeep:
                return self._last_pose
            if self._pending_reinsert:
                raise RuntimeError("could not reinsert the target into SUMO")
            log.warning("target vanished from SUMO; reinserting it")
            last = self._last_pose
            self._reinsert()
            self._pending_reinsert = True
            if last is None:
                raise RuntimeError("the target vanished before its first pose")
            return last
        if not upkeep:
            return pose
        self._pending_reinsert = False
        self._last_pose = pose
        return pose

    def pose(self, upkeep: bool = True) -> TargetPose | None:
        """The target's pose from this step's subscription (None if SUMO has no target); with
        ``upkeep`` the route is kept ahead of the car (see :meth:`_upkeep`)."""
        ls = self._libsumo
        v = ls.vehicle
        try:
            res = v.getSubscriptionResults(TARGET_ID)
        except ls.TraCIException:
            return None
        if not res:
            return None
        road = res[_VAR_ROAD]
        if road == "":
            return None
        x, y = res[_VAR_POS]
        heading = math.radians(90.0 - res[_VAR_ANGLE])
        speed = res[_VAR_SPEED]
        on_junction = road.startswith(":")
        ri = int(res[_VAR_ROUTE_INDEX])
        route = self._route
        if not (0 <= ri < len(route)) or (not on_junction and self.net.edge_ids[route[ri]] != road):
            # our copy of SUMO's route is out of step (should not happen): read SUMO's own
            route = self._route = [self.net.index.get(eid, -1) for eid in ls.vehicle.getRoute(TARGET_ID)]
            ri = int(ls.vehicle.getRouteIndex(TARGET_ID))
            if not (0 <= ri < len(route)) or route[ri] < 0 or \
                    (not on_junction and self.net.edge_ids[route[ri]] != road):
                raise RuntimeError(f"target on {road} is not on its route in SUMO, or off the road network")
            self._route_pos = min(self._route_pos, ri - 1)
        e = route[ri]  # the normal edge the car is on, or the last one it was on (on a junction)
        if upkeep:
            self._upkeep(e, ri)
        if not on_junction:
            lane = res[_VAR_LANE]
            lane_len = self._lane_len.get(lane)
            if lane_len is None:
                lane_len = self._lane_len[lane] = ls.lane.getLength(lane)
            frac = min(1.0, max(0.0, res[_VAR_LANEPOS] / lane_len)) if lane_len > 0 else 0.0
            s = self._s_on_edge(e, frac)
        else:
            s = float(self.net.length[e])
        return TargetPose(float(x), float(y), heading, e, s, float(speed), on_junction)

    def _s_on_edge(self, e: int, frac: float) -> float:
        """Map SUMO's lane fraction onto our junction-to-junction polyline (the lane is its middle part)."""
        L = float(self.net.length[e])
        pts = self.net.polyline(e)
        head = math.dist(self.net.node_xy[self.net.from_node[e]], pts[1]) if len(pts) > 2 else 0.0
        tail = math.dist(pts[-2], self.net.node_xy[self.net.to_node[e]]) if len(pts) > 2 else 0.0
        mid = max(0.0, L - head - tail)
        return min(L, head + frac * mid)

    def _upkeep(self, e: int, ri: int) -> None:
        """At a pose read: the car is on (or just past, on a junction) edge ``e``, route index ``ri``.

        Keeps the route ``ROUTE_AHEAD`` junction choices ahead of ``e``, and more while the chosen
        edges are shorter together than the car can drive before the next pose read
        (``max_speed · lookahead_s`` plus a margin). Each choice is drawn uniformly among SUMO's
        successors of the edge before it, in order, so the sequence of turns depends only on the world
        generator, not on how often the pose is read. SUMO's route index says which chosen edges the
        car has passed, also when every read falls on a junction: OSM nets have normal lanes much
        shorter than our junction-to-junction edges (and 0.2 m edges between close junctions), which
        the car crosses between two reads.
        """
        route = self._route
        if self.keep_sequence:  # the normal edges entered since the last read, in order
            self.edge_sequence.extend(route[self._route_pos + 1:ri + 1])
        self._last_edge = e
        self._route_pos = ri
        ahead = route[ri + 1:]
        reach = self._max_speed * self.lookahead_s + LOOKAHEAD_MARGIN_M
        length = self.net.length
        if len(ahead) >= ROUTE_AHEAD and sum(float(length[x]) for x in ahead[:-1]) >= reach:
            return
        while len(ahead) < ROUTE_AHEAD or sum(float(length[x]) for x in ahead[:-1]) < reach:
            succ = self.net.successors(ahead[-1] if ahead else e)
            ahead.append(int(succ[int(self._rng.integers(len(succ)))]))
            self.turns += 1
        # SUMO keeps the edges already driven in the route (its route index stays): so does our copy
        self._route = route[:ri + 1] + ahead
        self._libsumo.vehicle.setRoute(TARGET_ID, [self.net.edge_ids[x] for x in self._route[ri:]])

    @property
    def time_s(self) -> float:
        return float(self._libsumo.simulation.getTime())
