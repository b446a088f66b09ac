"""What every benchmark shares: the keys, the rows' configurations, the networks and the scenarios of a run.

A :class:`Bench` is one run of the benchmarks: the repository checkout it measures (its ``scenarios/`` and
``networks/`` folders), whether it is a quick smoke run, the networks loaded so far, one warm
:class:`cosim.engine.Runner` for the in-process rows, and the notes the run collects (a network that could
not be had, for instance).
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

#: the keys of the JSON (and of ``--only``), in the report's order
KEYS = ("filter_step_us", "reference_filter_step_us", "fusion_us", "plan_us", "rtf", "time_share", "rtf_rrd",
        "rrd_mb_per_uav_min", "trials_per_min", "peak_rss_mb", "scale", "rtf_fusion", "rtf_planner", "rtf_team",
        "rtf_motion", "rtf_track", "next_hop", "los_us", "rtf_canyon", "threads", "users")
#: the maps of the users' rows (``users``): scenario file and network
USER_MAPS = {"grid9": ("paper_sim_grid9.toml", "grid9"),
             "aguascalientes_downtown": ("aguascalientes_paper.toml", "aguascalientes_downtown"),
             "aguascalientes_centro": ("aguascalientes_paper.toml", "aguascalientes_centro"),
             "monaco": ("aguascalientes_paper.toml", "monaco")}
GROUPS = ("sumo", "filters", "fusion", "planning", "other")
MICRO_NETS = ("lab_grid", "aguascalientes_centro", "aguascalientes_full")
TRIAL_NET = "aguascalientes_centro"
TRIAL_CONFIGS = ("A2D100P3", "A4D100P3", "A6D100P5")
SCALE_NET = "grid30"
FUSION_NET = "aguascalientes_downtown"  # the downtown city: search area + margin
#: scale rows on grid30: A{U}D{radius %}{rule}, and A4 with 20 000 particles
SCALE_ROWS = tuple((f"A{u}D20Hel", f"A{u}D20P3", ["comms.fusion=hellinger"]) for u in (4, 20, 50, 100)) + tuple(
    (f"A{u}D100HelJ", f"A{u}D100P3", ["comms.fusion=hellinger_joint"]) for u in (4, 20, 50, 100)) + (
    ("A4D100Hel N20000", "A4D100P3", ["comms.fusion=hellinger", "filter.particles=20000"]),)
#: the same at the downtown city's E (412 edges), for the growth law in E
SCALE_ROWS_DOWNTOWN = tuple((f"A{u}D100HelJ", f"A{u}D100P3", ["comms.fusion=hellinger_joint"]) for u in (4, 20, 50))
CANYON_NET = "monaco"
CANYON_CONFIGS = {"plain": [], "occlusion": ["camera.occlusion=true"], "obstacle": ["comms.model=obstacle"],
                  "both": ["camera.occlusion=true", "comms.model=obstacle"]}
PLANNER_CONFIGS = {"mi": [], "eig": ["planner.kind=eig"], "eig_coord": ["planner.kind=eig", "planner.coordinate=true"]}
FUSION_RULES = ("hellinger", "hellinger_joint", "geometric", "channel", "measurements", "centralized", "none")
TEAM_CONFIGS = {**{mode: [f"planner.team={mode}"] for mode in ("independent", "sequential", "partition")},
                "bins_25": ["comms.bins_m=25"]}
MOTION_CONFIGS = {"random_turns": [], "trips_random_turns": ['target.behaviour="trips"'],
                  "trips_turn_model": ['target.behaviour="trips"', 'filter.motion="turn_model"'],
                  "trips_destinations": ['target.behaviour="trips"', 'filter.motion="destinations"'],
                  "trips_street": ['target.behaviour="trips"', 'filter.motion="destinations"', 'filter.speed="street"']}
#: search and track (issue 35): the paper's team and the follow planner run to the limit after the acquisition
TRACK_CONFIGS = {"search": [], "track_mi": ['sim.mission="track"'],
                 "track_follow": ['sim.mission="track"', 'planner.kind="follow"', 'filter.speed="street"',
                                  'target.behaviour="trips"']}
#: the paper's settings, where scenarios/aguascalientes_paper.toml is missing
PAPER_OVERRIDES = ["camera.alpha=0.01", "camera.beta=0.05", "agents.speed_mps=10.0", "target.max_speed_mps=4.0",
                   "agents.altitude_m=40.0"]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def median_us(samples_s: list[float]) -> float:
    return statistics.median(samples_s) * 1e6


def fmt(v, unit=""):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return (f"{v:,.0f}" if abs(v) >= 100 else f"{v:,.2f}") + unit
    return str(v) + unit


def parse_config(cfg: str) -> tuple[int, float, int]:
    """``A4D100P3`` -> (4 UAVs, radius_frac 1.0, horizon 3)."""
    a = cfg.index("A"), cfg.index("D"), cfg.index("P")
    return int(cfg[a[0] + 1:a[1]]), int(cfg[a[1] + 1:a[2]]) / 100.0, int(cfg[a[2] + 1:])


def config_overrides(cfg: str, net_name: str, max_time_s: float) -> list[str]:
    """The ``--set`` overrides of configuration ``cfg`` on ``net_name``, trials censored at ``max_time_s``."""
    n, frac, P = parse_config(cfg)
    return [f"agents.count={n}", f"comms.radius_frac={frac}", f"planner.horizon_edges={P}",
            f"sim.max_time_s={max_time_s}", f'network.name="{net_name}"']


def net_altitude(name: str) -> float:
    return 20.0 if name == "lab_grid" else 40.0


class Bench:
    """One run of the benchmarks over the checkout ``root`` (its ``scenarios/`` and ``networks/``).

    ``reference`` is the plain reference filter's class (``tools/reference_filter.py``), or None: the
    ``reference_filter_step_us`` rows are then skipped with a note.
    """

    def __init__(self, root: str | Path, *, quick: bool = False, reference=None):
        self.root = Path(root).resolve()
        self.quick = quick
        self.reference = reference
        self.notes: list[str] = []
        self.nets: dict = {}
        self.held_runner = None

    # -------------------------------------------------------------- the run's shape
    @property
    def trial_s(self) -> float:
        """``sim.max_time_s`` of whole trials."""
        return 30.0 if self.quick else 120.0

    @property
    def seeds(self) -> list[int]:
        return list(range(2 if self.quick else 5))

    def pick(self, quick, full):
        """``quick`` in a smoke run, else ``full``."""
        return quick if self.quick else full

    @property
    def paper_toml(self) -> Path:
        return self.root / "scenarios" / "aguascalientes_paper.toml"

    @property
    def canyon_toml(self) -> Path:
        return self.root / "scenarios" / "monaco_canyon.toml"

    def note(self, msg: str) -> None:
        self.notes.append(msg)
        print(f"note: {msg}", file=sys.stderr, flush=True)

    # -------------------------------------------------------------- networks, scenarios, the runner
    def net(self, name: str):
        """The RoadNetwork ``name`` (importing a net with a recipe in ``networks/``), or None with a note."""
        if name in self.nets:
            return self.nets[name]
        from cosim.common.errors import UserError
        from cosim.osm import import_recipe
        from cosim.world.cache import network_path, resolve_network
        from cosim.world.network import load_network

        net = None
        recipe = self.root / "networks" / f"{name}.toml"
        if not network_path(name).exists() and recipe.exists():
            log(f"importing {name} from {recipe.relative_to(self.root)} into the cache ...")
            try:
                import_recipe(str(recipe))
            except UserError as exc:
                self.note(f"{name}: import failed ({exc}); skipped")
        try:
            net = load_network(resolve_network(name))
        except UserError as exc:
            self.note(f"{name}: not available ({exc}); skipped")
        self.nets[name] = net
        return net

    def scenario_args(self, cfg: str, net_name: str, max_time_s: float, extra=()) -> tuple[str | None, list[str]]:
        """The scenario file and overrides of configuration ``cfg`` (the paper's scenario, or its settings)."""
        over = config_overrides(cfg, net_name, max_time_s) + list(extra)
        if self.paper_toml.exists():
            return str(self.paper_toml), over
        return None, PAPER_OVERRIDES + over

    def scenario(self, net_name: str, cfg: str, max_time_s: float, extra=()):
        from cosim.config.scenario import load_scenario

        path, over = self.scenario_args(cfg, net_name, max_time_s, extra)
        return load_scenario(path, over)

    @property
    def runner(self):
        """One :class:`cosim.engine.Runner` for every in-process trial of the run (it stays warm)."""
        if self.held_runner is None:
            from cosim.engine import Runner

            self.held_runner = Runner()
        return self.held_runner
