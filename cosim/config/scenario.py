"""Scenario files: TOML validated into typed dataclasses with defaults.

The defaults *are* the built-in lab-grid scenario (the paper's §5.3 lab experiment scaled x40), so
``cosim run`` needs no file. ``--set dotted.key=value`` overrides any key; the value is read as a TOML
value (``3``, ``0.5``, ``true``, ``[64, 50]``, ``"mi"``) or, failing that, as a bare string.

Pairs of alternative keys: ``network.file`` / ``network.name`` and ``comms.radius_m`` /
``comms.radius_frac``. A file sets at most one of each pair; a ``--set`` of either overrides the
file's choice.

Every problem (unknown key, wrong type, value out of range) is a :class:`~cosim.errors.UserError`
naming the file and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.agents.camera import DEFAULT_ALPHA, DEFAULT_BETA
from cosim.agents.radio import OBSTACLE_DEFAULTS
from cosim.belief.motion import SPEED_MODELS
from cosim.common.errors import UserError
from cosim.common.settings import check_type, make_settings, setting_names, settings_class, settings_dict
from cosim.config.toml import parse_override, read_toml
from cosim.planning.team import DEFAULT_PARTITION_WEIGHT, TEAM_MODES
from cosim.world.buildings import DEFAULT_HEIGHT_M
from cosim.world.routes import DEFAULT_MAX_DESTINATIONS, DEFAULT_TURN_MODEL_ROUTES, MOTION_MODELS


@dataclass
class NetworkConfig:
    file: str | None = None  # a SUMO .net.xml, relative to the scenario file
    name: str | None = "lab_grid"  # a network in the cache folder (built-in or imported)
    buildings: str | None = None  # a buildings file (NAME.buildings.npz); default: the one beside the net
    building_height_m: float = DEFAULT_HEIGHT_M  # height of buildings without height or building:levels tags


@dataclass
class AgentsConfig:
    count: int = 2
    speed_mps: float = 20.0
    altitude_m: float = 20.0
    collision_radius_m: float = 5.0
    avoidance_step_m: float = 3.0  # UAV i's avoidance altitude is altitude_m + (i+1) * step
    climb_rate_mps: float = 3.0
    start: list | None = None  # optional [[x, y], ...] in network metres, one per UAV


@dataclass
class CameraConfig:
    enabled: bool = True
    alpha: float = DEFAULT_ALPHA  # false-positive rate  P(z=1 | target outside the footprint)
    beta: float = DEFAULT_BETA  # false-negative rate  P(z=0 | target inside the footprint)
    fov_deg: list = field(default_factory=lambda: [64.0, 50.0])  # horizontal, vertical
    rate_hz: float = 4.0
    occlusion: bool = False  # buildings block the view; roads in tunnels are never seen (needs buildings)
    sensor: str = "binary"  # the detector (cosim.agents.sensor.SENSORS: "binary", the paper's) or "module:attr"
    #: the sensor's own settings (its ``Settings``), set at load; not a key
    settings: Any = field(default=None, metadata={"key": False})
    #: every component key given in [camera], the chosen sensor's and others' (kept for to_dict); not a key
    options: dict = field(default_factory=dict, metadata={"key": False})


@dataclass
class FilterConfig:
    particles: int = 4000
    resample_threshold: float = 0.5  # resample when N_eff < threshold * N
    refresh_prob: float = 0.002  # per particle per frame: re-appear uniformly anywhere on the network
    speed_noise_mps: float = 1.0  # std of the speed random walk per sqrt(second)
    motion: str = "random_turns"  # "random_turns" (the paper's) | "turn_model" | "destinations" (cosim.world.routes)
    turn_model_routes: int = DEFAULT_TURN_MODEL_ROUTES  # turn_model: SUMO routes it is estimated from
    destinations_max: int = DEFAULT_MAX_DESTINATIONS  # destinations: most destination edges (a sample beyond)
    speed: str = "paper"  # the particles' speeds: "paper" (random walk over [0, v_max]) | "street" (cosim.belief.motion)
    junction_stop_prob: float = 0.0  # street: a car stops at a junction without lights with this probability (measured 0)
    junction_wait_s: float = 2.0  # street: ... for an exponential wait of this mean, s


@dataclass
class CommsConfig:
    radius_m: float | None = 60.0
    radius_frac: float | None = None  # fraction of the map size (bounding-box diagonal)
    rate_hz: float = 4.0
    loss_prob: float = 0.0
    fusion: str = "hellinger"  # a registered fusion rule (cosim.belief.rules.FUSION_RULES) or "module:attr"
    bins_m: float = 0.0  # pmf cells: 0 = whole edges (the paper); else sub-edge bins of at most this length, m
    model: str = "disk"  # "disk": every pair within the radius; "obstacle": path loss + buildings (needs buildings)
    tx_power_dbm: float = OBSTACLE_DEFAULTS["tx_power_dbm"]  # obstacle model (defaults: Veins' example)
    ref_loss_db: float = OBSTACLE_DEFAULTS["ref_loss_db"]  # free-space loss at 1 m (5.89 GHz)
    path_loss_exponent: float = OBSTACLE_DEFAULTS["path_loss_exponent"]
    wall_loss_db: float = OBSTACLE_DEFAULTS["wall_loss_db"]  # per wall crossed below a roof (Sommer et al. 2011)
    metre_loss_db: float = OBSTACLE_DEFAULTS["metre_loss_db"]  # per metre below a roof (Sommer et al. 2011)
    rx_threshold_dbm: float = OBSTACLE_DEFAULTS["rx_threshold_dbm"]  # the least received power that decodes
    #: the fusion rule's own settings (its ``Settings``: e.g. measurements' relay_hops), set at load; not a key
    settings: Any = field(default=None, metadata={"key": False})
    #: every component key given in [comms], the chosen rule's and others' (kept for to_dict); not a key
    options: dict = field(default_factory=dict, metadata={"key": False})


@dataclass
class PlannerConfig:
    kind: str = "mi"  # a registered planner (cosim.planning.PLANNERS: mi, eig, random, random_goal) or "module:attr"
    horizon_edges: int = 3
    team: str = "independent"  # team coordination (cosim.planning.team): independent | sequential | partition
    partition_weight: float = DEFAULT_PARTITION_WEIGHT  # team "partition": weight of the mass outside a UAV's cell
    coordinate: bool = False  # the first name of team = "sequential" (true sets it)
    #: the planner's own settings (its ``Settings``: e.g. eig's horizon_s), set at load; not a key
    settings: Any = field(default=None, metadata={"key": False})
    #: every component key given in [planner], the chosen planner's and others' (kept for to_dict); not a key
    options: dict = field(default_factory=dict, metadata={"key": False})


@dataclass
class TargetConfig:
    max_speed_mps: float = 8.0
    behaviour: str = "random_turns"  # "random_turns" (the paper's) | "trips" (SUMO-routed; cosim.world.traffic)


@dataclass
class TrafficConfig:
    background_vehicles: int = 0


#: what a trial is for (``sim.mission``; the end conditions are :mod:`cosim.engine.mission`'s): "search" ends at the
#: acquisition (the paper's), "track" runs to ``sim.max_time_s`` and keeps custody of the car
MISSIONS = ("search", "track")


@dataclass
class SimConfig:
    dt: float = 0.05
    max_time_s: float = 900.0
    mission: str = "search"  # "search" (ends at the acquisition) | "track" (runs to max_time_s)


@dataclass
class TrackConfig:
    loss_s: float = 10.0  # a custody gap longer than this is a loss (sim.mission = "track")
    near_m: float = 50.0  # the belief's mass within this distance of the car is measured


@dataclass
class VizConfig:
    particle_rate_hz: float = 1.0
    pmf_rate_hz: float = 1.0
    tick_rate_hz: float = 4.0
    particle_subsample: int = 500


@dataclass
class Scenario:
    name: str = "lab_grid"
    description: str = ""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    agents: AgentsConfig = field(default_factory=AgentsConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    comms: CommsConfig = field(default_factory=CommsConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    target: TargetConfig = field(default_factory=TargetConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    viz: VizConfig = field(default_factory=VizConfig)
    source: str | None = None  # the scenario file, if any (not a key)
    base_dir: str | None = None  # folder that relative paths are resolved against (not a key)

    # ----------------------------------------------------------- derived
    def ticks(self, rate_hz: float) -> int:
        """Period in ticks of ``sim.dt`` for a rate (validated to be a whole number)."""
        return max(1, round(1.0 / (rate_hz * self.sim.dt)))

    def network_file_path(self) -> Path | None:
        """The ``network.file`` this scenario names, resolved against its folder (None for a cached
        network: :func:`cosim.world.cache.scenario_network` finds or builds that one)."""
        if not self.network.file:
            return None
        p = Path(self.network.file)
        if not p.is_absolute() and self.base_dir:
            p = Path(self.base_dir) / p
        return p

    def comm_radius(self, map_size_m: float) -> float:
        if self.comms.radius_frac is not None:
            return float(self.comms.radius_frac) * map_size_m
        return float(self.comms.radius_m or 0.0)

    def to_dict(self) -> dict[str, Any]:
        """Every key with its value (the summary's ``config``): the sections' keys, and in ``planner``, ``comms``
        and ``camera`` the chosen component's settings with any other component keys the scenario gave."""
        d: dict[str, Any] = {"name": self.name, "description": self.description}
        for sec in _SECTIONS:
            obj = getattr(self, sec)
            d[sec] = {k: copy.deepcopy(getattr(obj, k)) for k in _keys(sec)}
            if sec in _COMPONENT_SECTIONS:
                d[sec].update(copy.deepcopy(obj.options))
                d[sec].update(settings_dict(obj.settings))
        return d


_SECTIONS = {f.name: f.type for f in dataclasses.fields(Scenario)
             if f.name not in ("name", "description", "source", "base_dir")}
_PAIRS = {("network", "file"): ("network", "name"), ("network", "name"): ("network", "file"),
          ("comms", "radius_m"): ("comms", "radius_frac"), ("comms", "radius_frac"): ("comms", "radius_m")}


def _section_class(name: str):
    return {"network": NetworkConfig, "agents": AgentsConfig, "camera": CameraConfig, "filter": FilterConfig,
            "comms": CommsConfig, "planner": PlannerConfig, "target": TargetConfig, "traffic": TrafficConfig,
            "sim": SimConfig, "track": TrackConfig, "viz": VizConfig}[name]


def _keys(section: str) -> list[str]:
    """The keys of a section's own dataclass (not its components' settings)."""
    return [f.name for f in dataclasses.fields(_section_class(section)) if f.metadata.get("key", True)]


def _field_types(section: str) -> dict[str, Any]:
    return {f.name: f.type for f in dataclasses.fields(_section_class(section)) if f.metadata.get("key", True)}


#: the sections whose component (``planner.kind``, ``comms.fusion``, ``camera.sensor``) owns keys of them, and its
#: registry
_COMPONENT_SECTIONS = {"planner": "kind", "comms": "fusion", "camera": "sensor"}


def _registry(section: str):
    if section == "planner":
        from cosim.planning import PLANNERS

        return PLANNERS
    if section == "camera":
        from cosim.agents.sensor import SENSORS

        return SENSORS
    from cosim.belief.rules import FUSION_RULES

    return FUSION_RULES


def _component_keys(section: str, chosen: Any) -> dict[str, Any]:
    """key -> the component whose ``Settings`` declares it: the chosen component first, then every registered one."""
    out: dict[str, Any] = {}
    reg = _registry(section)
    for comp in [chosen] + [reg.resolve(n) for n in reg.names()]:
        for k in setting_names(comp):
            out.setdefault(k, comp)
    return out


def _split_key(key: str, file: str | None) -> tuple[str, str | None]:
    parts = key.split(".")
    if len(parts) == 1 and parts[0] in ("name", "description"):
        return parts[0], None
    if len(parts) != 2 or parts[0] not in _SECTIONS:
        raise UserError(f"unknown key (sections: {', '.join(_SECTIONS)})", file=file, key=key)
    return parts[0], parts[1]


def build_scenario(data: dict[str, Any], overrides: list[tuple[str, Any]] = (), *,
                   source: str | None = None, base_dir: str | None = None) -> Scenario:
    """Validate a scenario mapping (as read from TOML) plus ``overrides`` into a :class:`Scenario`.

    The planner and the fusion rule are resolved here, once (an alias becomes its registered name), and
    their own keys (their ``Settings``, :mod:`cosim.common.settings`) are checked and built into
    ``planner.settings`` / ``comms.settings``; a key that neither the section nor any registered component of
    it declares is unknown. Every problem is a :class:`UserError` naming the file (for a file's key) and the key.
    """
    file = source
    merged: dict[str, dict[str, Any]] = {}
    origin: dict[tuple[str, str], str | None] = {}  # (section, key) -> the file that gave it (None: --set)
    top: dict[str, Any] = {}

    def check_static(sec: str, kk: str, where: str | None) -> None:
        if sec not in _COMPONENT_SECTIONS and kk not in _keys(sec):
            raise UserError(f"unknown key (known in [{sec}]: {', '.join(sorted(_keys(sec)))})", file=where,
                            key=f"{sec}.{kk}")

    for k, v in data.items():
        if k in ("name", "description"):
            top[k] = check_type(v, "str", k, file)
            continue
        if k not in _SECTIONS:
            raise UserError(f"unknown section (sections: {', '.join(_SECTIONS)})", file=file, key=k)
        if not isinstance(v, dict):
            raise UserError("must be a table", file=file, key=k)
        for kk in v:
            check_static(k, kk, file)
            origin[(k, kk)] = file
        merged[k] = dict(v)
    for (sec, key), (osec, okey) in _PAIRS.items():
        if key < okey and key in merged.get(sec, {}) and okey in merged.get(osec, {}):
            if merged[sec][key] is not None and merged[osec][okey] is not None:
                raise UserError(f"set only one of {sec}.{key} and {osec}.{okey}", file=file, key=f"{sec}.{key}")
    # a file that names one of a pair clears the other's default
    for (sec, key), (osec, okey) in _PAIRS.items():
        if merged.get(sec, {}).get(key) is not None:
            merged.setdefault(osec, {}).setdefault(okey, None)
    for key, value in overrides:
        sec, kk = _split_key(key, None)
        if kk is None:
            top[sec] = check_type(value, "str", sec, None)
            continue
        check_static(sec, kk, None)
        merged.setdefault(sec, {})[kk] = value
        origin[(sec, kk)] = None
        pair = _PAIRS.get((sec, kk))
        if pair is not None and value is not None:
            merged.setdefault(pair[0], {})[pair[1]] = None
    sections = {}
    for sec in _SECTIONS:
        cls, types_ = _section_class(sec), _field_types(sec)
        given = merged.get(sec, {})
        kwargs = {k: check_type(v, types_[k], f"{sec}.{k}", origin.get((sec, k), file))
                  for k, v in given.items() if k in types_}
        if sec in _COMPONENT_SECTIONS:
            kwargs.update(_component(sec, kwargs, given, origin, file, base_dir))
        sections[sec] = cls(**kwargs)
    p = sections["planner"]
    if p.coordinate:  # the first name of sequential coordination
        if p.team not in ("independent", "sequential"):
            raise UserError(f"planner.coordinate = true means team = 'sequential', but team is {p.team!r}",
                            file=origin.get(("planner", "coordinate"), file), key="planner.coordinate")
        p.team = "sequential"
    sc = Scenario(**top, **sections, source=source, base_dir=base_dir)
    validate(sc)
    return sc


def _component(sec: str, kwargs: dict, given: dict, origin: dict, file: str | None,
               base_dir: str | None) -> dict[str, Any]:
    """A component section's component (resolved, its canonical name), its settings and the other component
    keys given (as ``kwargs`` for the section's dataclass)."""
    kind_key = _COMPONENT_SECTIONS[sec]
    reg = _registry(sec)
    spec = kwargs.get(kind_key, getattr(_section_class(sec)(), kind_key))
    comp = reg.resolve(spec, base_dir=base_dir, file=file)
    declared = _component_keys(sec, comp)
    options = {}
    for k, v in given.items():
        if k in kwargs:
            continue
        where = origin.get((sec, k), file)
        if k not in declared:
            known = sorted(set(_keys(sec)) | set(declared))
            raise UserError(f"unknown key (known in [{sec}]: {', '.join(known)})", file=where, key=f"{sec}.{k}")
        st = settings_class(declared[k])
        options[k] = check_type(v, {f.name: f.type for f in dataclasses.fields(st)}[k], f"{sec}.{k}", where)
    settings = None
    for c in {id(c): c for c in [comp, *(declared[k] for k in options)]}.values():  # each declaring component
        try:  # checks its keys; the chosen one's become the settings
            st = make_settings(c, {k: v for k, v in options.items() if declared[k] is c}, section=sec, file=file)
        except UserError as exc:  # named with the file only when the key came from it
            k = (exc.key or "").partition(".")[2]
            raise UserError(exc.message, file=origin.get((sec, k), file), key=exc.key) from None
        settings = st if c is comp else settings
    return {kind_key: reg.canonical(spec), "options": options, "settings": settings}


def validate(sc: Scenario) -> None:
    """Range checks; raise :class:`UserError` naming the key and the file."""
    file = sc.source

    def bad(key: str, msg: str):
        raise UserError(msg, file=file, key=key)

    a, c, f, m, p, s = sc.agents, sc.camera, sc.filter, sc.comms, sc.planner, sc.sim
    if (sc.network.file is None) == (sc.network.name is None):
        bad("network.file", "set exactly one of network.file and network.name")
    if sc.network.file is not None:
        path = Path(sc.network.file)
        if not path.is_absolute() and sc.base_dir:
            path = Path(sc.base_dir) / path
        if not path.exists():
            bad("network.file", f"network file does not exist: {path}")
    if s.mission not in MISSIONS:
        bad("sim.mission", f"must be one of {', '.join(MISSIONS)}; got {s.mission!r}")
    for key, v in (("track.loss_s", sc.track.loss_s), ("track.near_m", sc.track.near_m)):
        if not (v > 0 and math.isfinite(v)):
            bad(key, f"must be a positive number, got {v!r}")
    if a.count < 1:
        bad("agents.count", f"must be at least 1, got {a.count}")
    for key, v in (("agents.speed_mps", a.speed_mps), ("agents.altitude_m", a.altitude_m),
                   ("agents.climb_rate_mps", a.climb_rate_mps), ("target.max_speed_mps", sc.target.max_speed_mps),
                   ("sim.dt", s.dt), ("sim.max_time_s", s.max_time_s), ("camera.rate_hz", c.rate_hz),
                   ("comms.rate_hz", m.rate_hz), ("viz.particle_rate_hz", sc.viz.particle_rate_hz),
                   ("viz.pmf_rate_hz", sc.viz.pmf_rate_hz), ("viz.tick_rate_hz", sc.viz.tick_rate_hz)):
        if v <= 0:
            bad(key, f"must be positive, got {v:g}")
    if a.collision_radius_m < 0:
        bad("agents.collision_radius_m", f"must be >= 0, got {a.collision_radius_m:g}")
    if a.avoidance_step_m < 0:
        bad("agents.avoidance_step_m", f"must be >= 0, got {a.avoidance_step_m:g}")
    if a.start is not None:
        if len(a.start) != a.count:
            bad("agents.start", f"needs one [x, y] per UAV: {a.count} UAVs, {len(a.start)} positions")
        for i, pt in enumerate(a.start):
            if not (isinstance(pt, list) and len(pt) == 2 and all(isinstance(v, (int, float)) and not
                                                                  isinstance(v, bool) for v in pt)):
                bad("agents.start", f"position {i} must be [x, y] in metres, got {pt!r}")
        for i in range(len(a.start)):
            for j in range(i + 1, len(a.start)):
                d = math.dist(a.start[i], a.start[j])
                if d < 2 * a.collision_radius_m:
                    bad("agents.start", f"positions {i} and {j} are {d:.2f} m apart, closer than twice "
                                        f"the collision radius ({2 * a.collision_radius_m:g} m)")
    for key, v in (("camera.alpha", c.alpha), ("camera.beta", c.beta)):
        if not 0.0 <= v < 1.0:
            bad(key, f"must be in [0, 1), got {v:g}")
    if c.alpha + c.beta >= 1.0:
        bad("camera.alpha", f"alpha + beta must be < 1 (a sensor no better than chance), got "
                            f"{c.alpha:g} + {c.beta:g}")
    if len(c.fov_deg) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < 180
                                      for v in c.fov_deg):
        bad("camera.fov_deg", f"must be [horizontal, vertical] degrees in (0, 180), got {c.fov_deg!r}")
    if f.particles < 1:
        bad("filter.particles", f"must be at least 1, got {f.particles}")
    if not 0.0 <= f.resample_threshold <= 1.0:
        bad("filter.resample_threshold", f"must be in [0, 1], got {f.resample_threshold:g}")
    if not 0.0 <= f.refresh_prob < 1.0:
        bad("filter.refresh_prob", f"must be in [0, 1), got {f.refresh_prob:g}")
    if f.speed_noise_mps < 0:
        bad("filter.speed_noise_mps", f"must be >= 0, got {f.speed_noise_mps:g}")
    if f.speed not in SPEED_MODELS:
        bad("filter.speed", f"must be one of {', '.join(SPEED_MODELS)}; got {f.speed!r}")
    if not 0.0 <= f.junction_stop_prob <= 1.0:
        bad("filter.junction_stop_prob", f"must be in [0, 1], got {f.junction_stop_prob:g}")
    if not (f.junction_wait_s >= 0.0 and math.isfinite(f.junction_wait_s)):
        bad("filter.junction_wait_s", f"must be a time >= 0 s, got {f.junction_wait_s!r}")
    if f.motion not in MOTION_MODELS:
        bad("filter.motion", f"must be one of {', '.join(MOTION_MODELS)}; got {f.motion!r}")
    if f.turn_model_routes < 1:
        bad("filter.turn_model_routes", f"must be at least 1, got {f.turn_model_routes}")
    if f.destinations_max < 1:
        bad("filter.destinations_max", f"must be at least 1, got {f.destinations_max}")
    from cosim.world.traffic import TARGET_BEHAVIOURS  # here: traci is not worth importing with the module

    if sc.target.behaviour not in TARGET_BEHAVIOURS:
        bad("target.behaviour", f"must be one of {', '.join(TARGET_BEHAVIOURS)}; got {sc.target.behaviour!r}")
    if (m.radius_m is None) == (m.radius_frac is None):
        bad("comms.radius_m", "set exactly one of comms.radius_m and comms.radius_frac")
    if m.radius_m is not None and m.radius_m < 0:
        bad("comms.radius_m", f"must be >= 0, got {m.radius_m:g}")
    if m.radius_frac is not None and m.radius_frac < 0:
        bad("comms.radius_frac", f"must be >= 0, got {m.radius_frac:g}")
    if not 0.0 <= m.loss_prob <= 1.0:
        bad("comms.loss_prob", f"must be in [0, 1], got {m.loss_prob:g}")
    if not (m.bins_m >= 0.0 and math.isfinite(m.bins_m)):
        bad("comms.bins_m", f"must be a length >= 0 in metres (0: whole edges), got {m.bins_m:g}")
    if m.model not in ("disk", "obstacle"):
        bad("comms.model", f"must be 'disk' or 'obstacle', got {m.model!r}")
    if not (sc.network.building_height_m > 0 and math.isfinite(sc.network.building_height_m)):
        bad("network.building_height_m", f"must be a positive height in metres, got {sc.network.building_height_m!r}")
    if m.path_loss_exponent <= 0:
        bad("comms.path_loss_exponent", f"must be positive, got {m.path_loss_exponent:g}")
    for key, v in (("comms.wall_loss_db", m.wall_loss_db), ("comms.metre_loss_db", m.metre_loss_db)):
        if v < 0:
            bad(key, f"must be >= 0 dB, got {v:g}")
    if p.horizon_edges < 1:
        bad("planner.horizon_edges", f"must be at least 1, got {p.horizon_edges}")
    if p.team not in TEAM_MODES:
        bad("planner.team", f"must be one of {', '.join(TEAM_MODES)}; got {p.team!r}")
    if not 0.0 <= p.partition_weight <= 1.0:
        bad("planner.partition_weight", f"must be in [0, 1], got {p.partition_weight:g}")
    if sc.traffic.background_vehicles < 0:
        bad("traffic.background_vehicles", f"must be >= 0, got {sc.traffic.background_vehicles}")
    if sc.viz.particle_subsample < 1:
        bad("viz.particle_subsample", f"must be at least 1, got {sc.viz.particle_subsample}")
    for key, rate in (("camera.rate_hz", c.rate_hz), ("comms.rate_hz", m.rate_hz),
                      ("viz.particle_rate_hz", sc.viz.particle_rate_hz), ("viz.pmf_rate_hz", sc.viz.pmf_rate_hz),
                      ("viz.tick_rate_hz", sc.viz.tick_rate_hz)):
        period = 1.0 / (rate * s.dt)
        if period < 1 - 1e-9 or abs(period - round(period)) > 1e-6 * max(1.0, period):
            bad(key, f"period 1/{rate:g} s is not a whole number of ticks of sim.dt = {s.dt:g} s")


def resolve_components(sc: Scenario) -> tuple[Any, Any]:
    """The planner and fusion-rule implementations ``planner.kind`` and ``comms.fusion`` name (registered
    names or ``"module:attr"`` importable from the scenario's folder or ``sys.path``). Raises
    :class:`UserError` naming the key and the known names; changes nothing."""
    from cosim.belief.rules import FUSION_RULES
    from cosim.planning import PLANNERS

    planner = PLANNERS.resolve(sc.planner.kind, base_dir=sc.base_dir, file=sc.source)
    rule = FUSION_RULES.resolve(sc.comms.fusion, base_dir=sc.base_dir, file=sc.source)
    return planner, rule


def check_sandbox(sc: Scenario) -> None:
    """With ``--sandbox``: a scenario's file paths must stay inside its own folder or the cache folder.

    Relative paths are resolved against the scenario's folder; ``..`` or an absolute path that leads
    elsewhere (system locations, other users' files) is a :class:`UserError`.
    """
    if sc.network.file is None:
        return
    from cosim.world.cache import cache_dir

    path = sc.network_file_path().resolve()
    allowed = [cache_dir().resolve()]
    if sc.base_dir:
        allowed.append(Path(sc.base_dir).resolve())
    if not any(path.is_relative_to(a) for a in allowed):
        raise UserError(f"{path} is outside the scenario's folder and the cache folder (--sandbox)",
                        file=sc.source, key="network.file")


def load_scenario(path: str | Path | None = None, overrides: list[str] = ()) -> Scenario:
    """Read a scenario file (or the built-in defaults when ``path`` is None) with ``--set`` overrides."""
    parsed = [parse_override(o) for o in overrides]
    if path is None:
        return build_scenario({}, parsed)
    p = Path(path)
    data, _ = read_toml(p, what="scenario file")
    if "name" not in data:  # a file without a name is named after itself, not after the built-in default
        data = {"name": p.stem, **data}
    return build_scenario(data, parsed, source=str(p), base_dir=str(p.resolve().parent))
