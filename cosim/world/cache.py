"""The per-user cache folder where generated and imported networks live, and the built-in networks.

``COSIM_CACHE`` overrides the folder (tests point it at a temporary folder so that a stale cache can
never hide a broken import); otherwise ``$XDG_CACHE_HOME/cosim`` or ``~/.cache/cosim``. Networks are
``<cache>/networks/NAME.net.xml`` with ``NAME.meta.json`` beside them.

Built-in networks are generated with SUMO's ``netgenerate`` on first use, so ``cosim run`` works from
any folder without the repository's ``networks/`` recipes.
"""

from __future__ import annotations

import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

from cosim.common.atomic import temp_path, write_text
from cosim.common.errors import UserError


def cache_dir() -> Path:
    """The cache folder (not created)."""
    env = os.environ.get("COSIM_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cosim"


def networks_dir() -> Path:
    return cache_dir() / "networks"


def network_path(name: str) -> Path:
    """Where the network ``name`` lives in the cache (it may not exist yet)."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        raise UserError(f"invalid network name {name!r}: use letters, digits, '_' and '-'", key="network.name")
    return networks_dir() / f"{name}.net.xml"


def sumo_binary(tool: str) -> str:
    """Path of a SUMO tool (``netconvert``, ``netgenerate``) from the ``eclipse-sumo`` wheel."""
    import sumo  # the eclipse-sumo wheel; sets SUMO_HOME

    path = Path(sumo.SUMO_HOME) / "bin" / tool
    if not path.exists():
        raise UserError(f"SUMO tool {tool} not found at {path}; reinstall eclipse-sumo")
    return str(path)


@dataclass(frozen=True)
class GridRecipe:
    """A square grid made by ``netgenerate --grid``.

    ``anchor_lonlat`` gives the grid lon/lat: the network's origin (0, 0) sits at that lon/lat in a local
    transverse-Mercator projection. It is no place on Earth, so the recorder draws no world map for it
    (:func:`on_world_map`).
    """

    name: str
    number: int = 5
    length_m: float = 30.0
    lanes: int = 1
    speed_mps: float = 13.89
    anchor_lonlat: tuple[float, float] = (-96.7990, 32.7790)  # downtown Dallas, the paper's city

    @property
    def proj(self) -> str:
        """PROJ string of the grid's documented anchor (netgenerate writes no projection itself)."""
        lon, lat = self.anchor_lonlat
        return f"+proj=tmerc +lat_0={lat} +lon_0={lon} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"

    def args(self, out: Path) -> list[str]:
        return [
            sumo_binary("netgenerate"), "--grid",
            "--grid.number", str(self.number),
            "--grid.length", f"{self.length_m:g}",
            "--default.lanenumber", str(self.lanes),
            "--default.speed", f"{self.speed_mps:g}",
            "--seed", "1",
            "--output-file", str(out),
        ]


#: Networks that every installation can build by itself (no repository folders, no OSM data).
BUILTIN_GRIDS: dict[str, GridRecipe] = {
    # The paper's 5x5 lab grid (0.75 m blocks) scaled x40: 30 m blocks so SUMO junctions fit.
    "lab_grid": GridRecipe("lab_grid", number=5, length_m=30.0),
    # Larger grids: search takes minutes. grid6 keeps ~30 particles per edge at N = 4000.
    "grid6": GridRecipe("grid6", number=6, length_m=100.0),
    # 9 x 9 junctions of 60 m blocks: the studies' grid (the paper's settings: scenarios/paper_sim_grid9.toml)
    "grid9": GridRecipe("grid9", number=9, length_m=60.0),
    "grid10": GridRecipe("grid10", number=10, length_m=60.0),
    "grid30": GridRecipe("grid30", number=30, length_m=60.0),
}


def meta_path(net_path: str | os.PathLike) -> Path:
    """``NAME.meta.json`` beside the network ``NAME.net.xml``."""
    p = Path(net_path)
    return p.with_name(p.name.replace(".net.xml", ".meta.json"))


def on_world_map(net) -> bool:
    """Whether ``net`` (a :class:`~cosim.world.network.RoadNetwork`) may be drawn on a world map: it has a
    projection, and not only the documented anchor of a built-in grid (``anchor_lonlat`` in its meta), which
    gives lon/lat to a network that lies nowhere on Earth."""
    if not getattr(net, "has_geo", False):
        return False
    try:
        meta = json.loads(meta_path(net.path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return True
    return not (isinstance(meta, dict) and "anchor_lonlat" in meta)


def build_grid(recipe: GridRecipe, out: Path | None = None) -> Path:
    """Generate ``recipe`` with netgenerate into ``out`` (default: the cache) atomically."""
    out = Path(out) if out is not None else network_path(recipe.name)
    meta = {"name": recipe.name, "source": "netgenerate --grid", "grid_number": recipe.number,
            "grid_length_m": recipe.length_m, "anchor_lonlat": list(recipe.anchor_lonlat), "proj": recipe.proj}
    # meta first (it holds the projection): a reader that sees the net also sees its meta
    write_text(meta_path(out), json.dumps(meta, indent=2) + "\n")
    with temp_path(out) as tmp:
        tmp_net = tmp.with_suffix(".net.xml")
        try:
            proc = subprocess.run(recipe.args(tmp_net), capture_output=True, text=True, timeout=300)
            if proc.returncode != 0:
                raise UserError(f"netgenerate failed for {recipe.name}: {proc.stderr.strip()[-500:]}")
            os.replace(tmp_net, tmp)
        finally:
            if tmp_net.exists():
                tmp_net.unlink()
    return out


def resolve_network(name: str) -> Path:
    """The path of the cached network ``name``, generating built-in ones on first use.

    Raises a :class:`UserError` that names the import command when an OSM network is missing.
    """
    path = network_path(name)
    if path.exists():
        return path
    if name in BUILTIN_GRIDS:
        return build_grid(BUILTIN_GRIDS[name], path)
    recipe = recipe_path(name)
    if recipe is not None:
        how = f"`cosim import-osm --recipe {recipe}` (or `cosim import-osm --osm FILE --name {name}`)"
    else:
        cached = sorted(p.name[:-len(".net.xml")] for p in networks_dir().glob("*.net.xml"))
        known = ", ".join(sorted(set(cached) | set(BUILTIN_GRIDS)))
        how = (f"`cosim import-osm --osm FILE --name {name}` or `cosim import-osm --bbox S,W,N,E --name {name}` "
               f"(there is no recipe networks/{name}.toml; networks you can name now: {known})")
    raise UserError(f"network {name!r} is not in the cache ({path}); import it first with {how}", key="network.name")


#: the repository's network recipes (present in a source checkout, not in an installed package)
RECIPES_DIR = Path(__file__).resolve().parents[2] / "networks"


def recipe_path(name: str) -> Path | None:
    """The recipe ``networks/NAME.toml`` (or ``networks/online/NAME.toml``, the recipes that download) in the
    current folder or in the repository, as a path to type (relative to the current folder where it lies below
    it), or None."""
    for folder in (Path.cwd() / "networks", Path.cwd() / "networks" / "online", RECIPES_DIR, RECIPES_DIR / "online"):
        p = folder / f"{name}.toml"
        if p.is_file():
            try:
                return p.resolve().relative_to(Path.cwd().resolve())
            except ValueError:
                return p.resolve()
    return None


def scenario_network(sc) -> Path:
    """The network file scenario ``sc`` runs on: its ``network.file`` (resolved against its folder) or
    the cached network ``network.name`` (a built-in grid is generated on first use)."""
    path = sc.network_file_path()
    if path is not None:
        return path
    try:
        return resolve_network(str(sc.network.name))
    except UserError as exc:  # name the scenario file that asked for it
        if exc.file is None and getattr(sc, "source", None):
            raise UserError(exc.message, file=sc.source, key=exc.key) from None
        raise
