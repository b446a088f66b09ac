"""Monte Carlo sweeps: the sweep file, its configurations and common-random-number seeds.

A sweep file (``sweeps/*.toml``) names a base scenario, a set of configurations (override sets, e.g.
the paper's ``A4D20P3`` or ``A2Rand``), the number of trials per configuration and a master seed. See
``docs/sweeps.md`` for the format.

Seeds (common random numbers)
    The world of trial ``k`` (target start and turns, background traffic, SUMO) comes from
    ``world_seed(master, k) = SeedSequence([master, k]).generate_state(1)[0]`` only, so every
    configuration faces the same target paths. The agents' streams come from
    ``agent_seed(master, k, name) = SeedSequence([master, k, config_key(name)]).generate_state(1)[0]``
    where ``config_key`` is the first 8 bytes (little endian) of ``sha256(name)``. Both are plain ints
    that ``cosim run --seed S --agent-seed A`` accepts, so any row can be re-run alone
    (``cosim sweep SWEEP --show CONFIG K``).

Execution
    Trials run in worker processes or on a Dask cluster: :mod:`cosim.study.executors`. The
    ``cosim sweep`` command that ties sweep, executors and store together is :mod:`cosim.cli.sweep`.

Store
    SQLite in WAL mode (:mod:`cosim.study.store`, the only module that speaks SQL), one row per
    (config, trial), each row committed as its trial finishes; a rerun skips stored rows.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from cosim.common.errors import UserError
from cosim.config.scenario import Scenario, build_scenario, parse_override, read_toml

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_TOP_KEYS = ("name", "description", "base", "trials", "seed", "cross", "set", "grid", "configs")


# ====================================================================== seeds
def config_key(name: str) -> int:
    """A stable 64-bit integer for a configuration name: the first 8 bytes of sha256, little endian.

    Never Python's ``hash()``, which is salted per process.
    """
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


def world_seed(master: int, k: int) -> int:
    """Seed of the world of trial ``k`` (target, traffic, SUMO): depends on (master, k) only."""
    return int(np.random.SeedSequence([int(master), int(k)]).generate_state(1)[0])


def agent_seed(master: int, k: int, name: str) -> int:
    """Seed of the agents' streams (cameras, filters, planners) of trial ``k`` of configuration ``name``."""
    return int(np.random.SeedSequence([int(master), int(k), config_key(name)]).generate_state(1)[0])


# ====================================================================== sweep file
@dataclass(frozen=True)
class ConfigSpec:
    """One named configuration: the overrides applied to the base scenario, in order."""

    name: str
    overrides: tuple[tuple[str, Any], ...]  # the sweep's [set] first, then the configuration's own
    origin: str  # "grid", "configs", or "cross:NAME" (configs.NAME at a grid point)


@dataclass
class Sweep:
    path: Path
    name: str
    description: str
    base: Path | None  # absolute path of the base scenario, None = built-in defaults
    trials: int
    seed: int
    configs: list[ConfigSpec]
    file_hash: str  # sha256 of the sweep file's bytes
    _base_data: dict = field(default_factory=dict, repr=False)
    _scenarios: dict = field(default_factory=dict, repr=False)
    cli_overrides: tuple[str, ...] = ()  # cosim sweep --set KEY=VALUE, applied last to every configuration
    grid_keys: tuple[str, ...] = ()  # the [grid] table's keys

    def config(self, name: str) -> ConfigSpec:
        for c in self.configs:
            if c.name == name:
                return c
        raise UserError(f"no configuration {name!r} (have: {', '.join(c.name for c in self.configs)})",
                        file=str(self.path), key="configs")

    def scenario(self, name: str) -> Scenario:
        """The validated scenario of configuration ``name`` (built once)."""
        if name not in self._scenarios:
            self._scenarios[name] = self._build(self.config(name))
        return self._scenarios[name]

    def _build(self, spec: ConfigSpec) -> Scenario:
        if self.base is not None:
            source, base_dir = str(self.base), str(self.base.parent)
        else:  # no base: relative paths in overrides are relative to the sweep file
            source, base_dir = None, str(self.path.resolve().parent)
        try:
            return build_scenario(self._base_data, list(spec.overrides), source=source, base_dir=base_dir)
        except UserError as exc:
            cli = {o.split("=", 1)[0].strip(): o for o in self.cli_overrides}
            if exc.key in cli:  # the value came from the command line, not from the sweep file
                raise UserError(f"{exc.message} (configuration {spec.name})", key=f"--set {cli[exc.key]}") from None
            explicit = spec.name if spec.origin == "configs" else spec.origin.partition(":")[2]
            table = "grid" if spec.origin == "grid" else f"configs.{explicit}"
            keys = [k for k, _ in spec.overrides]
            if exc.key in keys:
                in_table = spec.origin == "configs" or (spec.origin != "grid" and exc.key not in self.grid_keys)
                key = f"{table}.{exc.key}" if in_table else f"grid.{exc.key}"
                raise UserError(f"{exc.message} (configuration {spec.name})", file=str(self.path),
                                key=key) from None
            raise UserError(f"{exc} (configuration {spec.name})", file=str(self.path), key=table) from None

    def tasks(self) -> int:
        return self.trials * len(self.configs)


def _flatten(table: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """``{"agents": {"count": 2}, "planner.kind": "mi"}`` -> ``[("agents.count", 2), ("planner.kind", "mi")]``."""
    out = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(_flatten(v, key + "."))
        else:
            out.append((key, v))
    return out


def _grid_part(key: str, value: Any) -> str:
    """Name fragment of one grid value: ``A4``, ``D20``, ``P3`` as in the paper's Fig. 8."""
    if key == "agents.count":
        return f"A{value}"
    if key == "comms.radius_frac":
        return f"D{round(100 * float(value))}"
    if key == "planner.horizon_edges":
        return f"P{value}"
    if key == "comms.radius_m":
        return f"C{float(value):g}"
    if key == "target.max_speed_mps":
        return f"V{float(value):g}"
    if key == "comms.fusion":
        return f"_{value}"
    if key == "planner.kind":
        return {"random": "Rand", "random_goal": "RandGoal", "mi": "MI"}.get(str(value), str(value))
    short = key.split(".")[-1]
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return f"_{short}{re.sub(r'[^A-Za-z0-9.+-]', '', text)}"


def load_sweep(path: str | os.PathLike, overrides: Iterable[str] = ()) -> Sweep:
    """Read and validate a sweep file; every configuration's scenario is built (and so validated).

    ``overrides`` (``"key=value"``, as ``cosim sweep --set``) apply to every configuration after the
    file's ``[set]``; they are part of the sweep's identity (its hash), so a store made without them
    is not mixed with one made with them.
    """
    overrides = tuple(overrides)
    extra_ov = tuple(parse_override(o) for o in overrides)
    p = Path(path)
    file = str(p)
    data, raw = read_toml(p, what="sweep file")
    for k in data:
        if k not in _TOP_KEYS:
            raise UserError(f"unknown key (known: {', '.join(_TOP_KEYS)})", file=file, key=k)

    def need(key, kind, default=None):
        v = data.get(key, default)
        if v is None:
            raise UserError("must be set", file=file, key=key)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise UserError(f"must be {kind.__name__}, got {type(v).__name__} {v!r}", file=file, key=key)
        return v

    name = need("name", str, p.stem)
    description = need("description", str, "")
    trials = need("trials", int)
    if trials < 1:
        raise UserError(f"must be at least 1, got {trials}", file=file, key="trials")
    seed = need("seed", int)
    if seed < 0:
        raise UserError(f"must be >= 0 (a SeedSequence entropy), got {seed}", file=file, key="seed")
    cross = data.get("cross", False)
    if not isinstance(cross, bool):
        raise UserError(f"must be true or false, got {cross!r}", file=file, key="cross")

    base = None
    base_data: dict = {}
    if "base" in data:
        base_text = need("base", str)
        base = Path(base_text)
        if not base.is_absolute():
            base = p.resolve().parent / base
        base = Path(os.path.normpath(base))
        if not base.exists():
            raise UserError(f"base scenario does not exist: {base}", file=file, key="base")
        base_data, _ = read_toml(base, what="base scenario")

    common = data.get("set", {})
    if not isinstance(common, dict):
        raise UserError("must be a table of overrides applied to every configuration", file=file, key="set")
    common_ov = tuple(_flatten(common)) + extra_ov

    configs: list[ConfigSpec] = []
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise UserError("must be a table of key = [values]", file=file, key="grid")
    grid_items = _flatten(grid)
    for key, values in grid_items:
        if not isinstance(values, list) or not values:
            raise UserError("must be a non-empty list of values", file=file, key=f"grid.{key}")
    combos = []  # (name, overrides) of the grid's product
    if grid_items:
        keys = [k for k, _ in grid_items]
        for combo in itertools.product(*(v for _, v in grid_items)):
            combos.append(("".join(_grid_part(k, v) for k, v in zip(keys, combo)).lstrip("_"),
                           tuple(zip(keys, combo))))
    explicit = data.get("configs", {})
    if not isinstance(explicit, dict):
        raise UserError("must be a table of [configs.NAME] tables", file=file, key="configs")
    for cname, table in explicit.items():
        if not isinstance(table, dict):
            raise UserError("must be a table of overrides", file=file, key=f"configs.{cname}")
    if cross and not (combos and explicit):
        raise UserError("cross = true needs both a [grid] and [configs.NAME] tables (every configuration is "
                        "crossed with every grid point)", file=file, key="cross")
    if cross:  # every explicit configuration at every grid point: NAME_<grid name>, the grid's keys last
        for cname, table in explicit.items():
            for gname, gov in combos:
                configs.append(ConfigSpec(f"{cname}_{gname}", common_ov + tuple(_flatten(table)) + gov,
                                          f"cross:{cname}"))
    else:
        configs += [ConfigSpec(g, common_ov + gov, "grid") for g, gov in combos]
        configs += [ConfigSpec(c, common_ov + tuple(_flatten(t)), "configs") for c, t in explicit.items()]
    if not configs:
        raise UserError("no configurations: add a [grid] or [configs.NAME] tables", file=file)
    seen: set[str] = set()
    for c in configs:
        if not _NAME_RE.match(c.name):
            raise UserError(f"configuration name {c.name!r} must be letters, digits, '_', '.', '+', '-'",
                            file=file, key=f"configs.{c.name}")
        if c.name in seen:
            raise UserError(f"configuration {c.name!r} is defined twice (the grid names its "
                            "configurations A{{n}}D{{pct}}P{{p}}; rename the explicit one)",
                            file=file, key=f"configs.{c.name}")
        seen.add(c.name)

    sw = Sweep(path=p, name=name, description=description, base=base, trials=trials, seed=seed,
               configs=configs, file_hash=hashlib.sha256(raw + "".join(f"\n--set {o}" for o in overrides)
                                                         .encode()).hexdigest(), _base_data=base_data,
               cli_overrides=overrides, grid_keys=tuple(k for k, _ in grid_items))
    if base is not None:
        try:
            build_scenario(base_data, [], source=str(base), base_dir=str(base.parent))
        except UserError as exc:
            if exc.file is None:
                exc.file = str(base)
            raise
    for c in configs:
        sw.scenario(c.name)
    return sw


# ====================================================================== reproduction
def toml_value(v: Any) -> str:
    """A TOML literal that :func:`cosim.config.scenario.parse_override` reads back as ``v``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return {math.inf: "inf", -math.inf: "-inf"}.get(v, "nan")
        return repr(v)
    if isinstance(v, str):  # a TOML basic string: escape quotes, backslashes and control characters
        body = "".join(f"\\u{ord(ch):04x}" if ord(ch) < 0x20 or ord(ch) == 0x7F
                       else "\\" + ch if ch in '"\\' else ch for ch in v)
        return f'"{body}"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def run_argv(sw: Sweep, name: str, k: int) -> tuple[str | None, list[str]]:
    """``(folder to run in or None, argv)`` of the ``cosim run`` that reproduces row (name, k) exactly.

    The base scenario is given by its absolute path (the summary records the path it was loaded from).
    Without a base, a relative ``network.file`` is relative to the sweep file, so the command must run
    in the sweep file's folder.
    """
    spec = sw.config(name)
    if not 0 <= k < sw.trials:
        raise UserError(f"trial index must be in 0..{sw.trials - 1}, got {k}", file=str(sw.path), key="trials")
    argv = ["cosim", "run"]
    run_dir = None
    if sw.base is not None:
        argv.append(str(sw.base))
    elif any(key == "network.file" and isinstance(v, str) and not Path(v).is_absolute()
             for key, v in spec.overrides):
        run_dir = str(sw.path.resolve().parent)
    for key, v in spec.overrides:
        argv += ["--set", f"{key}={toml_value(v)}"]
    argv += ["--seed", str(world_seed(sw.seed, k)), "--agent-seed", str(agent_seed(sw.seed, k, name))]
    return run_dir, argv


def show_command(sw: Sweep, name: str, k: int) -> str:
    run_dir, argv = run_argv(sw, name, k)
    cmd = shlex.join(argv)
    return f"cd {shlex.quote(run_dir)} && {cmd}" if run_dir else cmd


def scenario_hash(sc: Scenario) -> str:
    return hashlib.sha256(json.dumps(sc.to_dict(), sort_keys=True).encode()).hexdigest()
