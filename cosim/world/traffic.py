"""Traffic: SUMO (through libsumo) drives the target car, and optional background traffic.

Target behaviours (``target.behaviour``)
---------------------------------------
``"random_turns"`` (the default) is the paper's model (§5.1): at every junction the target takes one
of the allowed next edges uniformly at random, forever. SUMO has no such mode, so we choose the next
edge ourselves with the trial's world generator as soon as the car enters an edge (SUMO then sees the
turn coming and slows for it) and extend its route with ``vehicle.setRoute([current, next])``.
Internal ``:junction`` edges are skipped; while the car crosses a junction its *true edge* is the last
normal edge.

``"trips"``: the target drives a chain of trips. Each destination edge ``d`` is drawn with the
trial's world generator from

    q(d | o) ∝ area_length[d] · [d ≠ o],

uniform over road length inside the search area (:attr:`RoadNetwork.area_length`; the whole network
without a search area), where ``o`` is the edge the trip starts on (the previous destination): one
uniform number ``u`` per draw, ``d = searchsorted(cumsum(area_length), u · sum, "right")``, drawn again
while ``d = o``. Uniform over length, not randomTrips' fringe weighting: it is the target's start
prior already (the filters' prior), a filter can draw it with one ``searchsorted``, and the "fringe"
of our nets is the import's cut through the city (the margin's border), not where trips begin or
end. SUMO's router takes the car from ``o`` to ``d`` (:func:`simulation.findRoute` with the router
type below, applied with ``vehicle.setRoute``); the car drives all of ``d`` and then follows the next
trip, whose destination is drawn when the route ahead needs it (so the draws depend only on the world
generator, not on how often the pose is read). A trip is done when the car leaves its destination
edge (:attr:`Traffic.trips_done`). A destination the router cannot reach is skipped and counted
(:attr:`Traffic.unreachable_destinations`) and another is drawn (a draw of ``o`` itself is drawn again,
uncounted); after ``MAX_DRAWS`` draws in a row without a trip the car takes one uniformly random
successor that SUMO drives onto (:attr:`Traffic.detours`) and draws from there, so a trip never hangs.

Routing weights: SUMO's travel times on the free-flow speeds (edge length / speed limit, plus SUMO's
junction costs) for a passenger car, the same for every trial of a network: the router vehicle type
``ROUTER_TYPE`` is SUMO's default passenger type with speed factor 1 and no speed deviation. Not
``vehicle.changeTarget``: that routes with the target's own capped maximum speed (with 8 m/s every
street is equally fast, so it would drive shortest-distance routes), and the route tables of
:mod:`cosim.world.routes` are per network, not per target speed. A router type with a speed
deviation would draw its speed factor from SUMO's random stream on every ``findRoute`` and change the
background traffic (measured: it does; with no deviation it does not). The weights do not follow the
traffic (no ``device.rerouting``): traffic lights, background traffic (``traffic.background_vehicles``)
and car following set the car's *speed* along its route, ``target.max_speed_mps`` caps it.

libsumo runs one simulation per process and a second ``start()`` silently reloads the running one;
:class:`Traffic` makes that explicit (a second live instance raises) and closes SUMO on exit. The
first start of a process costs a few hundred milliseconds; :meth:`Traffic.reset` reloads SUMO with
``simulation.load`` for the next trial, which is much cheaper (sweeps reuse it). Route tables ask
SUMO's router in a child process (:func:`cosim.world.routes.router_routes`), so they never touch a running
trial.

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
ROUTER_TYPE = "router_t"  # SUMO's default passenger type, speed factor 1, no deviation: the routing weights
TARGET_BEHAVIOURS = ("random_turns", "trips")
MAX_DRAWS = 50  # destination draws in a row before a trip gives up and the car takes a random successor
_VAR_ROAD, _VAR_POS, _VAR_ANGLE = tc.VAR_ROAD_ID, tc.VAR_POSITION, tc.VAR_ANGLE
_VAR_SPEED, _VAR_LANE, _VAR_LANEPOS = tc.VAR_SPEED, tc.VAR_LANE_ID, tc.VAR_LANEPOSITION
_VAR_ROUTE_INDEX = tc.VAR_ROUTE_INDEX


def import_libsumo():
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


def destination_weights(net: RoadNetwork) -> np.ndarray:
    """float64[E]: the unnormalised weights of a trip's destination, ``area_length`` (see the module docstring).

    Without two edges of positive length in the search area, every edge's length (a trip needs two).
    """
    w = net.area_length
    return w if np.count_nonzero(w) >= 2 else net.length


def draw_destination(cum: np.ndarray, rng: np.random.Generator) -> int:
    """One draw of an edge with probability ∝ its weight, ``cum`` the cumulative weights: one uniform number."""
    return min(int(np.searchsorted(cum, rng.random() * cum[-1], side="right")), len(cum) - 1)


def add_router_type(ls) -> None:
    """Define ``ROUTER_TYPE`` in the loaded simulation (types vanish on every load)."""
    if ROUTER_TYPE not in ls.vehicletype.getIDList():
        ls.vehicletype.copy("DEFAULT_VEHTYPE", ROUTER_TYPE)
        ls.vehicletype.setSpeedFactor(ROUTER_TYPE, 1.0)
        ls.vehicletype.setSpeedDeviation(ROUTER_TYPE, 0.0)


def find_route(ls, a: str, b: str) -> tuple[list[str], float] | None:
    """SUMO's fastest route from edge ``a`` to edge ``b`` for ``ROUTER_TYPE``: (edge ids, travel time s), or
    None when there is none (SUMO answers with an empty route; an unknown edge raises)."""
    try:
        stage = ls.simulation.findRoute(a, b, vType=ROUTER_TYPE)
    except ls.TraCIException:
        return None
    if not stage.edges:
        return None
    return list(stage.edges), float(stage.travelTime)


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
        self.behaviour = "random_turns"
        self.trips_done = 0  # trips: destinations reached (the car left the destination edge)
        self.unreachable_destinations = 0  # trips: destinations drawn that SUMO's router could not reach
        self.detours = 0  # trips: random successors taken after MAX_DRAWS unreachable destinations in a row
        self._dest_cum = np.zeros(0)
        self._plan: list[tuple[int, int]] = []  # trips: (route index, edge) of the destinations not yet left
        self._route_dirty = False  # trips: our route ahead is not SUMO's yet (after a reinsertion)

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
              background_vehicles: int = 0, max_time_s: float = 3600.0,
              behaviour: str = "random_turns") -> TargetPose:
        """Start (or, if this instance already runs, reload) SUMO and insert the target.

        ``behaviour`` is ``"random_turns"`` or ``"trips"`` (see the module docstring); ``rng`` is the
        trial's world generator, which draws the start, the turns or the destinations.
        """
        if behaviour not in TARGET_BEHAVIOURS:
            raise ValueError(f"unknown target behaviour {behaviour!r} (known: {', '.join(TARGET_BEHAVIOURS)})")
        self.behaviour = behaviour
        if Traffic._live is not None and Traffic._live is not self:
            raise RuntimeError("a SUMO simulation is already running in this process (libsumo allows one); "
                               "close it first or reuse it with Traffic.reset()")
        libsumo = import_libsumo()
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
        self.trips_done = self.unreachable_destinations = self.detours = 0
        self._plan = []
        self._route_dirty = False
        if self.behaviour == "trips":
            add_router_type(ls)
            self._dest_cum = np.cumsum(destination_weights(self.net))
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
        if self.behaviour == "trips":  # the same destinations, routed afresh from where the car is put back
            pending, self._plan = [d for _, d in self._plan], []
            for d in pending:
                if not self._route_to(self._route, d):
                    self.unreachable_destinations += 1
            self._route_dirty = True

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
            # trips: the destinations on SUMO's route stay planned (the next upkeep plans on from its end)
            self._plan = [(i, d) for i, d in self._plan if i < len(route) and route[i] == d]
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
            s = self.net.lane_spans[e][0]
        return TargetPose(float(x), float(y), heading, e, s, float(speed), on_junction)

    def _s_on_edge(self, e: int, frac: float) -> float:
        """Map SUMO's lane fraction onto our junction-to-junction polyline (the lane is its middle part)."""
        L, head, mid = self.net.lane_spans[e]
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
        if self.behaviour == "trips":
            self._upkeep_trips(ri)
            return
        ahead = route[ri + 1:]
        if self._covers(ahead):
            return
        while not self._covers(ahead):
            succ = self.net.successors(ahead[-1] if ahead else e)
            ahead.append(int(succ[int(self._rng.integers(len(succ)))]))
            self.turns += 1
        # SUMO keeps the edges already driven in the route (its route index stays): so does our copy
        self._route = route[:ri + 1] + ahead
        self._libsumo.vehicle.setRoute(TARGET_ID, [self.net.edge_ids[x] for x in self._route[ri:]])

    def _covers(self, route: list[int], start: int = 0) -> bool:
        """Whether the route ahead of the car, ``route[start:]``, is long enough: ``ROUTE_AHEAD`` edges, and
        all but the last longer together than the car can drive before the next pose read
        (``max_speed · lookahead_s`` plus a margin). Stops adding lengths once they reach that far (a
        ``trips`` route runs a whole trip ahead)."""
        if len(route) - start < ROUTE_AHEAD:
            return False
        reach = self._max_speed * self.lookahead_s + LOOKAHEAD_MARGIN_M
        length = self.net.length
        total = 0.0
        for i in range(start, len(route) - 1):
            total += float(length[route[i]])
            if total >= reach:
                return True
        return False

    # --------------------------------------------------------------- trips
    def _upkeep_trips(self, ri: int) -> None:
        """``trips``: count the destinations the car has left and keep whole trips planned ahead of it."""
        plan = self._plan
        while plan and plan[0][0] < ri:
            plan.pop(0)
            self.trips_done += 1
        route = self._route
        if self._covers(route, ri + 1) and not self._route_dirty:
            return
        while not self._covers(route, ri + 1):
            self._plan_trip(route)
        self._route_dirty = False
        self._libsumo.vehicle.setRoute(TARGET_ID, [self.net.edge_ids[x] for x in route[ri:]])

    def _plan_trip(self, route: list[int]) -> None:
        """Append the next trip to ``route``: a destination drawn from q(d | o) (module docstring) from the
        route's last edge ``o``, and SUMO's route there; unreachable ones are skipped and counted."""
        origin = route[-1]
        cum = self._dest_cum
        for _ in range(MAX_DRAWS):
            d = draw_destination(cum, self._rng)
            if d != origin and self._route_to(route, d):
                return
            self.unreachable_destinations += d != origin
        # nothing reachable from here: one random turn (among those SUMO drives), then draw again from there
        ids = self.net.edge_ids
        succ = [int(b) for b in self.net.successors(origin)
                if (find_route(self._libsumo, ids[origin], ids[b]) or ([],))[0] == [ids[origin], ids[b]]]
        if not succ:
            raise RuntimeError(f"the target on edge {ids[origin]} can drive onto none of its successors in SUMO")
        route.append(succ[int(self._rng.integers(len(succ)))])
        self.detours += 1

    def _route_to(self, route: list[int], d: int) -> bool:
        """Extend ``route`` with SUMO's route from its last edge to destination ``d`` (planned); False if none."""
        if route[-1] == d:
            self._plan.append((len(route) - 1, d))
            return True
        found = find_route(self._libsumo, self.net.edge_ids[route[-1]], self.net.edge_ids[d])
        leg = [self.net.index.get(eid, -1) for eid in found[0]] if found else []
        if len(leg) < 2 or min(leg) < 0 or leg[0] != route[-1] or leg[-1] != d:
            return False  # no route, or one through edges outside our network
        route.extend(leg[1:])
        self._plan.append((len(route) - 1, d))
        return True

    @property
    def destination(self) -> int:
        """``trips``: the edge index of the target's current destination (-1 under ``random_turns``)."""
        return self._plan[0][1] if self._plan else -1

    def target_route(self) -> np.ndarray:
        """int32 edge indices of the target's route from the edge it is on (at the last upkeep) to its current
        destination, both included (``trips``); under ``random_turns``, the turns drawn ahead of it."""
        ri = max(self._route_pos, 0)
        end = self._plan[0][0] + 1 if self._plan else len(self._route)
        return np.asarray(self._route[ri:end], dtype=np.int32)

    def trip_counters(self) -> dict[str, int | str]:
        """What a trial's summary can report about the target's trips (all 0 under ``random_turns``)."""
        return {"behaviour": self.behaviour, "trips_done": self.trips_done,
                "unreachable_destinations": self.unreachable_destinations, "detours": self.detours}

    @property
    def time_s(self) -> float:
        return float(self._libsumo.simulation.getTime())
