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

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.agents.camera import DEFAULT_ALPHA, DEFAULT_BETA
from cosim.agents.radio import OBSTACLE_DEFAULTS
from cosim.common.errors import UserError
from cosim.config.toml import parse_override, read_toml
from cosim.planning.eig import DEFAULT_BEAM, DEFAULT_HORIZON_S, DEFAULT_SAMPLES, DEFAULT_SCORE, SCORES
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


@dataclass
class FilterConfig:
    particles: int = 4000
    resample_threshold: float = 0.5  # resample when N_eff < threshold * N
    refresh_prob: float = 0.002  # per particle per frame: re-appear uniformly anywhere on the network
    speed_noise_mps: float = 1.0  # std of the speed random walk per sqrt(second)
    motion: str = "random_turns"  # "random_turns" (the paper's) | "turn_model" | "destinations" (cosim.world.routes)
    turn_model_routes: int = DEFAULT_TURN_MODEL_ROUTES  # turn_model: SUMO routes it is estimated from
    destinations_max: int = DEFAULT_MAX_DESTINATIONS  # destinations: most destination edges (a sample beyond)


@dataclass
class CommsConfig:
    radius_m: float | None = 60.0
    radius_frac: float | None = None  # fraction of the map size (bounding-box diagonal)
    rate_hz: float = 4.0
    loss_prob: float = 0.0
    fusion: str = "hellinger"  # a registered fusion rule (cosim.belief.rules.FUSION_RULES) or "module:attr"
    relay_hops: int = 2  # fusion "measurements": how many times a camera frame is relayed onwards
    frame_max_age_s: float = 2.0  # fusion "measurements": older frames received are dropped, not applied
    geometric_floor: float = 1e-3  # fusion "geometric": each pmf mixed with this much of the uniform prior
    model: str = "disk"  # "disk": every pair within the radius; "obstacle": path loss + buildings (needs buildings)
    tx_power_dbm: float = OBSTACLE_DEFAULTS["tx_power_dbm"]  # obstacle model (defaults: Veins' example)
    ref_loss_db: float = OBSTACLE_DEFAULTS["ref_loss_db"]  # free-space loss at 1 m (5.89 GHz)
    path_loss_exponent: float = OBSTACLE_DEFAULTS["path_loss_exponent"]
    wall_loss_db: float = OBSTACLE_DEFAULTS["wall_loss_db"]  # per wall crossed below a roof (Sommer et al. 2011)
    metre_loss_db: float = OBSTACLE_DEFAULTS["metre_loss_db"]  # per metre below a roof (Sommer et al. 2011)
    rx_threshold_dbm: float = OBSTACLE_DEFAULTS["rx_threshold_dbm"]  # the least received power that decodes


@dataclass
class PlannerConfig:
    kind: str = "mi"  # a registered planner (cosim.planning.PLANNERS: mi, eig, random, random_goal) or "module:attr"
    horizon_edges: int = 3
    edge_target: str = "edge"  # "edge": |w - C_opt| (eq. 37) | "path": |w - C_opt / P|
    collision_cost: float = 10.0
    horizon_s: float = DEFAULT_HORIZON_S  # eig: seconds of flight a path looks ahead (with horizon_edges: first wins)
    samples: int = DEFAULT_SAMPLES  # eig: look-ahead particles drawn from the UAV's filter
    beam: int = DEFAULT_BEAM  # eig: partial paths kept per level (exhaustive below)
    score: str = DEFAULT_SCORE  # eig: "eig" (expected information of the frames) | "detect" (first-detection prob.)
    coordinate: bool = False  # UAVs send their plans with their messages; eig counts team mates' planned looks


@dataclass
class TargetConfig:
    max_speed_mps: float = 8.0
    behaviour: str = "random_turns"  # "random_turns" (the paper's) | "trips" (SUMO-routed; cosim.world.traffic)


@dataclass
class TrafficConfig:
    background_vehicles: int = 0


@dataclass
class SimConfig:
    dt: float = 0.05
    max_time_s: float = 900.0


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
        d = dataclasses.asdict(self)
        d.pop("source")
        d.pop("base_dir")
        return d


_SECTIONS = {f.name: f.type for f in dataclasses.fields(Scenario)
             if f.name not in ("name", "description", "source", "base_dir")}
_PAIRS = {("network", "file"): ("network", "name"), ("network", "name"): ("network", "file"),
          ("comms", "radius_m"): ("comms", "radius_frac"), ("comms", "radius_frac"): ("comms", "radius_m")}


def _section_class(name: str):
    return {"network": NetworkConfig, "agents": AgentsConfig, "camera": CameraConfig, "filter": FilterConfig,
            "comms": CommsConfig, "planner": PlannerConfig, "target": TargetConfig, "traffic": TrafficConfig,
            "sim": SimConfig, "viz": VizConfig}[name]


def _check_type(value: Any, tp: Any, key: str, file: str | None) -> Any:
    """Coerce/check ``value`` against a dataclass field annotation (given as a string)."""
    tp = {"int": int, "float": float, "bool": bool, "str": str, "list": list,
          "float | None": float | None, "str | None": str | None, "list | None": list | None}.get(tp, tp)
    allowed = typing.get_args(tp) if isinstance(tp, types.UnionType) else (tp,)
    if value is None:
        if type(None) in allowed:
            return None
        raise UserError("must be set (null is not allowed)", file=file, key=key)
    for t in allowed:
        if t is type(None):
            continue
        if t is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            v = float(value)
            if not math.isfinite(v):
                raise UserError(f"must be a finite number, got {value!r}", file=file, key=key)
            return v
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if t is bool and isinstance(value, bool):
            return value
        if t is str and isinstance(value, str):
            return value
        if t is list and isinstance(value, list):
            return value
    names = " or ".join("null" if t is type(None) else t.__name__ for t in allowed)
    raise UserError(f"must be {names}, got {type(value).__name__} {value!r}", file=file, key=key)


def _split_key(key: str, file: str | None) -> tuple[str, str | None]:
    parts = key.split(".")
    if len(parts) == 1 and parts[0] in ("name", "description"):
        return parts[0], None
    if len(parts) != 2 or parts[0] not in _SECTIONS:
        raise UserError(f"unknown key (sections: {', '.join(_SECTIONS)})", file=file, key=key)
    return parts[0], parts[1]


def build_scenario(data: dict[str, Any], overrides: list[tuple[str, Any]] = (), *,
                   source: str | None = None, base_dir: str | None = None) -> Scenario:
    """Validate a scenario mapping (as read from TOML) plus ``overrides`` into a :class:`Scenario`."""
    file = source
    merged: dict[str, dict[str, Any]] = {}
    top: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("name", "description"):
            top[k] = _check_type(v, "str", k, file)
            continue
        if k not in _SECTIONS:
            raise UserError(f"unknown section (sections: {', '.join(_SECTIONS)})", file=file, key=k)
        if not isinstance(v, dict):
            raise UserError("must be a table", file=file, key=k)
        names = {f.name for f in dataclasses.fields(_section_class(k))}
        for kk in v:
            if kk not in names:
                raise UserError(f"unknown key (known in [{k}]: {', '.join(sorted(names))})", file=file,
                                key=f"{k}.{kk}")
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
            top[sec] = _check_type(value, "str", sec, None)
            continue
        names = {f.name for f in dataclasses.fields(_section_class(sec))}
        if kk not in names:
            raise UserError(f"unknown key (known in [{sec}]: {', '.join(sorted(names))})", key=key)
        merged.setdefault(sec, {})[kk] = value
        pair = _PAIRS.get((sec, kk))
        if pair is not None and value is not None:
            merged.setdefault(pair[0], {})[pair[1]] = None
    sections = {}
    for sec in _SECTIONS:
        cls = _section_class(sec)
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in merged.get(sec, {}):
                kwargs[f.name] = _check_type(merged[sec][f.name], f.type, f"{sec}.{f.name}", file)
        sections[sec] = cls(**kwargs)
    sc = Scenario(**top, **sections, source=source, base_dir=base_dir)
    validate(sc)
    return sc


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
    if m.relay_hops < 0:
        bad("comms.relay_hops", f"must be >= 0, got {m.relay_hops}")
    if m.frame_max_age_s < 0:
        bad("comms.frame_max_age_s", f"must be >= 0, got {m.frame_max_age_s:g}")
    if not 0.0 < m.geometric_floor < 1.0:
        bad("comms.geometric_floor", f"must be in (0, 1), got {m.geometric_floor:g}")
    if m.model not in ("disk", "obstacle"):
        bad("comms.model", f"must be 'disk' or 'obstacle', got {m.model!r}")
    if not (sc.network.building_height_m > 0 and math.isfinite(sc.network.building_height_m)):
        bad("network.building_height_m", f"must be a positive height in metres, got {sc.network.building_height_m!r}")
    if m.path_loss_exponent <= 0:
        bad("comms.path_loss_exponent", f"must be positive, got {m.path_loss_exponent:g}")
    for key, v in (("comms.wall_loss_db", m.wall_loss_db), ("comms.metre_loss_db", m.metre_loss_db)):
        if v < 0:
            bad(key, f"must be >= 0 dB, got {v:g}")
    resolve_components(sc)
    if p.horizon_edges < 1:
        bad("planner.horizon_edges", f"must be at least 1, got {p.horizon_edges}")
    if p.edge_target not in ("edge", "path"):
        bad("planner.edge_target", f"must be 'edge' (eq. 37) or 'path' (C_opt / P); got {p.edge_target!r}")
    if p.collision_cost < 0:
        bad("planner.collision_cost", f"must be >= 0, got {p.collision_cost:g}")
    if not (p.horizon_s > 0 and math.isfinite(p.horizon_s)):
        bad("planner.horizon_s", f"must be a positive number of seconds, got {p.horizon_s!r}")
    if p.samples < 1:
        bad("planner.samples", f"must be at least 1, got {p.samples}")
    if p.beam < 1:
        bad("planner.beam", f"must be at least 1, got {p.beam}")
    if p.score not in SCORES:
        bad("planner.score", f"must be one of {', '.join(SCORES)}; got {p.score!r}")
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
    names, aliases or ``"module:attr"`` importable from the scenario's folder or ``sys.path``); an alias
    is replaced by its registered name. Raises :class:`UserError` naming the key and the known names."""
    from cosim.belief.rules import FUSION_RULES
    from cosim.planning import PLANNERS

    planner = PLANNERS.resolve(sc.planner.kind, base_dir=sc.base_dir, file=sc.source)
    rule = FUSION_RULES.resolve(sc.comms.fusion, base_dir=sc.base_dir, file=sc.source)
    sc.planner.kind = PLANNERS.canonical(sc.planner.kind)
    sc.comms.fusion = FUSION_RULES.canonical(sc.comms.fusion)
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
