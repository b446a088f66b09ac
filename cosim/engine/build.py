"""The builder: a scenario turned into the components of one trial (:class:`TrialParts`), and the kernels' warm-up.

:func:`build` makes them in a fixed order from the trial's seeds (:mod:`cosim.engine.seeds`): SUMO and the
target, the UAV team, the cameras, the planners, the buildings when the scenario needs them, the filters,
the radio and the fusion rule, and the belief backend that runs the filters and the rule
(:mod:`cosim.belief.backend`). The engine's loop (:class:`cosim.engine.simulation.Simulation`) only drives them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.agents.camera import Cameras, footprint_half_sizes
from cosim.agents.occlusion import Occlusion
from cosim.agents.radio import Radio
from cosim.agents.sensor import Sensor, make_sensor
from cosim.agents.uav import UAVTeam
from cosim.belief.backend import BeliefBackend, threads_now
from cosim.belief.bins import Bins
from cosim.belief.motion import street_speeds
from cosim.belief.bank import ParticleBank
from cosim.belief.rules import FusionContext, FusionRule, make_fusion_rule
from cosim.common.errors import UserError
from cosim.common.threads import CoreMonitor, set_threads
from cosim.config.scenario import Scenario
from cosim.engine.seeds import Streams, make_streams
from cosim.planning import Planner, make_planner
from cosim.world.buildings import Buildings, HeightGrid, buildings_and_grid, buildings_path
from cosim.world.network import RoadNetwork
from cosim.world.routes import destinations, turn_model
from cosim.world.traffic import TargetPose, Traffic


@dataclass
class TrialParts:
    """The components of one trial (read them; the engine's loop drives them)."""

    traffic: Traffic  #: SUMO and the target
    pose: TargetPose  #: the target's pose at the start
    streams: Streams  #: the trial's random generators
    team: UAVTeam  #: the UAVs' flight
    cameras: Cameras  #: footprints and detections
    planners: list[Planner]  #: one per UAV
    c_opt: float  #: eq. 35-36 for the cameras at cruise altitude (the sensor's :meth:`~Sensor.c_opt` there)
    comm_radius: float  #: r_d, m
    radio: Radio
    rule: FusionRule
    backend: BeliefBackend  #: the filters, their pmfs and the fusion rule's comms ticks
    buildings: Buildings | None = None  #: with camera occlusion or the obstacle radio
    height_grid: HeightGrid | None = None
    occlusion: Occlusion | None = None  #: with ``camera.occlusion``
    sensor: Sensor | None = None  #: the cameras' detector (``camera.sensor``), which planners and filters follow


def check_start_positions(net: RoadNetwork, start: np.ndarray, source: str | None = None) -> None:
    """A listed start position must lie over the map: within its bounding box grown by 10 % of its size."""
    x0, y0, x1, y1 = net.bbox
    m = 0.1 * net.size_m
    for i, (x, y) in enumerate(start):
        if not (x0 - m <= x <= x1 + m and y0 - m <= y <= y1 + m):
            raise UserError(f"position {i} ({x:g}, {y:g}) is off the network (its map spans x {x0:.0f}..{x1:.0f} m, "
                            f"y {y0:.0f}..{y1:.0f} m)", file=source, key="agents.start")


def compile_kernels(net: RoadNetwork, belief_worker: bool | None = None, parallel: bool | None = None) -> None:
    """Compile (or load from numba's cache) every kernel of the loop: the first run after an install
    pays it as start-up, not loop time. The belief worker's with ``belief_worker``, and the filters'
    row-parallel variants with ``parallel``; either if None when this process runs more than one thread now
    (:func:`build` calls this after it sets the trial's threads, so a later trial with more threads compiles
    what it adds at its start). Draws nothing from any trial's generators.

    A numba cache written by another version of cosim can name a type this version no longer has (numba
    unpickles a cache's index before it checks the source's stamp, and fails): the cache is then cleared
    (:func:`clear_kernel_cache`, with a warning) and the kernels compiled afresh."""
    try:
        _compile_kernels(net, belief_worker, parallel)
    except (AttributeError, ImportError) as exc:
        if "cosim" not in str(exc):
            raise
        import warnings

        n = clear_kernel_cache()
        warnings.warn(f"cosim: numba's cache of another cosim version could not be read ({exc}); cleared its "
                      f"{n} files, compiling the kernels afresh", RuntimeWarning, stacklevel=2)
        _compile_kernels(net, belief_worker, parallel)


def _compile_kernels(net: RoadNetwork, belief_worker: bool | None, parallel: bool | None) -> None:
    from cosim.agents import camera, radio, uav
    from cosim.belief import calibration, fusion, warmup, worker
    from cosim.planning import team

    warmup.compile_kernels(net, parallel)
    team.compile_kernels(net)
    if belief_worker or (belief_worker is None and threads_now() > 1):
        worker.compile_kernels(net)
    uav.compile_kernels(net)
    camera.compile_kernels()
    radio.compile_kernels()
    fusion.compile_kernels()
    calibration.compile_kernels()


def clear_kernel_cache() -> int:
    """Remove numba's cache files of cosim's kernels (``*.nbi``, ``*.nbc`` in the package's ``__pycache__``
    folders); returns how many went."""
    import cosim

    n = 0
    for p in Path(cosim.__file__).resolve().parent.rglob("__pycache__/*.nb[ic]"):
        p.unlink(missing_ok=True)
        n += 1
    return n


def scenario_sensor(sc: Scenario) -> Sensor:
    """The cameras' detector a scenario names (``camera.sensor`` with ``camera.alpha``, ``camera.beta`` and the
    sensor's own settings)."""
    c = sc.camera
    return make_sensor(c.sensor, c.alpha, c.beta, c.settings, base_dir=sc.base_dir, file=sc.source)


def planner_args(sc: Scenario, comm_radius_m: float, sensor: Sensor | None = None) -> dict:
    """What :func:`cosim.planning.make_planner` takes from a scenario besides the kind, the network, the UAV and
    its stream: the camera and its detector (``sensor``; default: the scenario's), the team, the planner's
    settings, the target's and the filters' speeds."""
    a, p = sc.agents, sc.planner
    along, across = footprint_half_sizes(a.altitude_m, tuple(sc.camera.fov_deg))
    return dict(alpha=sc.camera.alpha, beta=sc.camera.beta, sensor=scenario_sensor(sc) if sensor is None else sensor,
                altitude_m=a.altitude_m, horizon_edges=p.horizon_edges, settings=p.settings,
                n_uavs=a.count, collision_radius_m=a.collision_radius_m, comm_radius_m=comm_radius_m,
                speed_mps=a.speed_mps, frame_period_s=sc.ticks(sc.camera.rate_hz) * sc.sim.dt,
                half_along_m=float(along), half_across_m=float(across), target_max_speed_mps=sc.target.max_speed_mps,
                speed_noise_mps=sc.filter.speed_noise_mps, team=p.team, scenario=sc, base_dir=sc.base_dir)


def load_buildings(sc: Scenario, net: RoadNetwork) -> tuple[Buildings, HeightGrid]:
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

    _b.compile_kernels(net)
    return buildings_and_grid(p, sc.network.building_height_m, net.bbox)


def build(sc: Scenario, net: RoadNetwork, traffic: Traffic, seed: int, agent_seed: int, *,
          cores: CoreMonitor | None = None, timed: bool = False) -> TrialParts:
    """The components of the trial of ``sc`` on ``net`` with these seeds (SUMO started or reloaded on
    ``traffic``); ``cores`` measures the free cores the belief backend may use; ``timed``: a stage timer watches
    (the belief kernels then stay on the loop's thread)."""
    threads = set_threads()  # COSIM_THREADS, else every core (results do not depend on it)
    compile_kernels(net)
    U = sc.agents.count
    st = make_streams(seed, agent_seed, U)
    pose = traffic.start(seed=st.sumo_seed, rng=st.target, max_speed_mps=sc.target.max_speed_mps,
                         background_vehicles=sc.traffic.background_vehicles, max_time_s=sc.sim.max_time_s,
                         behaviour=sc.target.behaviour)
    a = sc.agents
    start = None
    if a.start is not None:
        start = np.asarray(a.start, dtype=float)
        check_start_positions(net, start, sc.source)
    team = UAVTeam(net, U, speed_mps=a.speed_mps, altitude_m=a.altitude_m, collision_radius_m=a.collision_radius_m,
                   avoidance_step_m=a.avoidance_step_m, climb_rate_mps=a.climb_rate_mps, start_xy=start)
    sensor = scenario_sensor(sc)
    cameras = Cameras(sc.camera.alpha, sc.camera.beta, tuple(sc.camera.fov_deg), st.camera, sensor=sensor)
    comm_radius = sc.comm_radius(net.area_size_m)  # comms.radius_frac: of the search area's size
    frame_dt = sc.ticks(sc.camera.rate_hz) * sc.sim.dt
    planners = [make_planner(sc.planner.kind, net, rng=st.planners[i], uav=i, **planner_args(sc, comm_radius, sensor))
                for i in range(U)]
    buildings = grid = occlusion = None
    if sc.camera.occlusion or sc.comms.model == "obstacle":
        buildings, grid = load_buildings(sc, net)
        if sc.camera.occlusion:
            occlusion = Occlusion(net, grid, buildings.hidden_edges(net))
    m = sc.comms
    rule = make_fusion_rule(m.fusion, sc, base_dir=sc.base_dir, file=sc.source)
    bank = None  # the filters (and so fusion) run only when some UAV's planner uses its belief
    if any(pl.uses_belief for pl in planners):
        f = sc.filter
        channels = bool(getattr(rule, "channels", False))  # (the channel rule's per-link log factors)
        bank = ParticleBank(net, U, f.particles, max_speed_mps=sc.target.max_speed_mps,
                            speed_noise_mps=f.speed_noise_mps, refresh_prob=f.refresh_prob,
                            resample_threshold=f.resample_threshold, rng=st.filters,
                            bins=Bins(net, sc.comms.bins_m), turn_cum=motion_turns(sc, net),
                            next_hop=motion_next_hop(sc, net), street=motion_street(sc, net), channels=channels,
                            channel_floor=getattr(m.settings, "channel_floor", 1e-3) if channels else 1e-3)
        if occlusion is not None:  # the UAVs know the building map: a particle their camera cannot see is outside
            bank.set_sight(grid, occlusion.hidden, default_z_m=a.altitude_m)
    radio = Radio(U, comm_radius, m.loss_prob, st.radio, model=m.model, grid=grid,
                  params={k: getattr(m, k) for k in ("tx_power_dbm", "ref_loss_db", "path_loss_exponent",
                                                      "wall_loss_db", "metre_loss_db", "rx_threshold_dbm")})
    if bank is not None:
        rule.setup(FusionContext(net=net, n_uavs=U, rng=st.fusion, bank=bank, frame_period_s=frame_dt, scenario=sc,
                                 settings=m.settings))
    backend = BeliefBackend(bank, rule, radio, frame_dt=frame_dt, observe=sc.camera.enabled, threads=threads,
                            free_cores=cores.free_cores() if cores is not None else float("inf"), timed=timed,
                            rule_name=m.fusion)
    return TrialParts(traffic=traffic, pose=pose, streams=st, team=team, cameras=cameras, planners=planners,
                      c_opt=planners[0].ctx.c_opt, comm_radius=comm_radius, radio=radio, rule=rule, backend=backend,
                      buildings=buildings, height_grid=grid, occlusion=occlusion, sensor=sensor)


def motion_turns(sc, net) -> np.ndarray | None:
    """The filters' turns at junctions (``filter.motion``): None for the paper's uniform turns, else the turn
    model's cumulative P(next | edge) (:func:`cosim.world.routes.turn_model`, built once per network and
    cached beside it)."""
    if sc.filter.motion == "turn_model":
        return turn_model(net, sc.filter.turn_model_routes).cum
    return None


def motion_next_hop(sc, net):
    """The filters' destinations (``filter.motion = "destinations"``): the network's next-hop table
    (:func:`cosim.world.routes.destinations`, built once per network and cached beside it), else None."""
    if sc.filter.motion == "destinations":
        return destinations(net, sc.filter.destinations_max)
    return None


def motion_street(sc, net):
    """The filters' street speeds (``filter.speed = "street"``: :func:`cosim.belief.motion.street_speeds`), else
    None (the paper's random walk)."""
    if sc.filter.speed == "street":
        f = sc.filter
        return street_speeds(net, sc.target.max_speed_mps, f.junction_stop_prob, f.junction_wait_s)
    return None
