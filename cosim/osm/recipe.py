"""Network recipes (``networks/NAME.toml``): a city to import, or one of the built-in grids.

A recipe names its source (``source.file``, an OSM file found by :func:`cosim.osm.source.find_osm_file`,
or ``source.bbox`` to download), an optional ``crop`` box and netconvert ``options``;
:func:`load_recipe` reads and checks one and :func:`import_recipe` builds it with
:func:`cosim.osm.pipeline.import_osm` (a ``kind = "grid"`` recipe builds a built-in grid instead).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from cosim.common.atomic import write_text
from cosim.common.errors import UserError
from cosim.osm.convert import net_counts, sumo_version
from cosim.osm.pipeline import ImportResult, import_osm, meta_path, output_path
from cosim.osm.prepare import DEFAULT_TYPEMAPS, BBox, parse_bbox
from cosim.osm.source import find_osm_file, repo_root
from cosim.world.cache import BUILTIN_GRIDS, build_grid


@dataclass
class Recipe:
    """A network recipe (``networks/NAME.toml``)."""

    path: Path
    name: str
    kind: str = "osm"  # "osm" or "grid"
    description: str = ""
    file: str | None = None  # source.file
    bbox: BBox | None = None  # source.bbox (download)
    overpass_url: str | None = None
    crop: BBox | None = None
    margin_m: float = 0.0  # with crop: the crop is the search area, the network spans it plus this margin
    grid: str | None = None
    lefthand: bool = False
    keep_tls: bool = False
    guess_tls: bool = False  # netconvert's --tls.guess (lights from the road layout)
    tls_guess_threshold_mps: float | None = None  # its --tls.guess.threshold (None: netconvert's 69.44 m/s)
    typemaps: tuple[str, ...] = DEFAULT_TYPEMAPS
    netconvert_args: tuple[str, ...] = ()


_RECIPE_KEYS = {"name", "kind", "description", "attribution", "source", "crop", "margin_m", "grid", "options"}
_SOURCE_KEYS = {"file", "bbox", "overpass_url"}
_OPTION_KEYS = {"lefthand", "keep_tls", "guess_tls", "tls_guess_threshold_mps", "typemaps", "netconvert_args"}


def load_recipe(path: str | os.PathLike) -> Recipe:
    """Read and check a recipe TOML file."""
    from cosim.config.scenario import read_toml

    p = Path(path).expanduser()
    if not p.is_file() and not p.is_absolute() and repo_root() is not None and (repo_root() / p).is_file():
        p = repo_root() / p
    f = str(p)
    data, _ = read_toml(p, what="recipe file", key="--recipe")

    def check_keys(table, allowed, prefix):
        if not isinstance(table, dict):
            raise UserError("expected a table", file=f, key=prefix.rstrip("."))
        for k in table:
            if k not in allowed:
                raise UserError(f"unknown key (allowed: {', '.join(sorted(allowed))})", file=f, key=prefix + k)

    check_keys(data, _RECIPE_KEYS, "")
    src = data.get("source", {})
    opts = data.get("options", {})
    check_keys(src, _SOURCE_KEYS, "source.")
    check_keys(opts, _OPTION_KEYS, "options.")
    name = data.get("name", p.name.removesuffix(".toml"))
    if not isinstance(name, str):
        raise UserError("expected a string", file=f, key="name")
    kind = data.get("kind", "osm")
    if kind not in ("osm", "grid"):
        raise UserError(f"expected 'osm' or 'grid', got {kind!r}", file=f, key="kind")
    r = Recipe(path=p, name=name, kind=kind, description=str(data.get("description", "")))
    for k in ("lefthand", "keep_tls", "guess_tls"):
        if k in opts:
            if not isinstance(opts[k], bool):
                raise UserError("expected true or false", file=f, key=f"options.{k}")
            setattr(r, k, opts[k])
    if "tls_guess_threshold_mps" in opts:
        v = opts["tls_guess_threshold_mps"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1e4:
            raise UserError(f"must be a speed sum in m/s, >= 0, got {v!r}", file=f,
                            key="options.tls_guess_threshold_mps")
        if not r.guess_tls:
            raise UserError("a threshold for guessed traffic lights needs options.guess_tls = true", file=f,
                            key="options.tls_guess_threshold_mps")
        r.tls_guess_threshold_mps = float(v)
    for k in ("typemaps", "netconvert_args"):
        if k in opts:
            v = opts[k]
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise UserError("expected a list of strings", file=f, key=f"options.{k}")
            setattr(r, k, tuple(v))
    if kind == "grid":
        grid = data.get("grid", name)
        if grid not in BUILTIN_GRIDS:
            raise UserError(f"unknown built-in grid {grid!r} (known: {', '.join(BUILTIN_GRIDS)})", file=f, key="grid")
        r.grid = grid
        return r
    if ("file" in src) == ("bbox" in src):
        raise UserError("give exactly one of source.file (a local OSM file) or source.bbox (download)",
                        file=f, key="source")
    if "file" in src:
        if not isinstance(src["file"], str):
            raise UserError("expected a file name", file=f, key="source.file")
        r.file = src["file"]
    else:
        r.bbox = parse_bbox(src["bbox"], key="source.bbox", file=f)
    if "overpass_url" in src:
        r.overpass_url = str(src["overpass_url"])
    if "crop" in data:
        r.crop = parse_bbox(data["crop"], key="crop", file=f)
    if "margin_m" in data:
        m = data["margin_m"]
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0 <= m < 5000:
            raise UserError(f"must be metres in [0, 5000), got {m!r}", file=f, key="margin_m")
        if r.crop is None and r.bbox is None:
            raise UserError("a margin needs a crop (or source.bbox): that box is the search area", file=f,
                            key="margin_m")
        r.margin_m = float(m)
    return r


def import_recipe(path: str | os.PathLike, *, name: str | None = None, out_dir: str | os.PathLike | None = None,
                  crop: BBox | None = None, lefthand: bool = False, keep_tls: bool = False,
                  overpass_url: str | None = None, timeout_s: float = 120.0, max_mb: float = 64.0,
                  margin_m: float | None = None, buildings: bool = True, guess_tls: bool = False,
                  guess_threshold_mps: float | None = None, typemaps: tuple[str, ...] = ()) -> ImportResult:
    """Build the network a recipe describes. Keyword arguments override (or add to) the recipe: ``typemaps``
    come after the recipe's, a ``guess_threshold_mps`` replaces the recipe's threshold."""
    r = load_recipe(path)
    name = name or r.name
    if r.kind == "grid":
        if guess_tls or typemaps or guess_threshold_mps is not None:
            raise UserError("traffic-light guessing and typemaps go with OSM imports, not a built-in grid",
                            file=str(r.path), key="kind")
        t0 = time.perf_counter()
        out = output_path(name, out_dir)
        build_grid(BUILTIN_GRIDS[r.grid], out)
        import numpy as np

        from cosim.world.network import load_network

        net = load_network(out)
        n_edges, n_junctions, _ = net_counts(out)
        meta_file = meta_path(out)
        meta = json.loads(meta_file.read_text(encoding="utf-8"))
        x0, y0, x1, y1 = net.bbox
        meta.update({"name": name, "recipe": str(r.path), "counts": {"edges": n_edges, "junctions": n_junctions,
                                                                      "traffic_lights": 0},
                     "edge_length_m": {"min": round(float(net.length.min()), 2), "median": round(float(np.median(net.length)), 2),
                                       "mean": round(float(net.length.mean()), 2),
                                       "max": round(float(net.length.max()), 2),
                                       "total": round(float(net.length.sum()), 1)},
                     "extent_m": [round(x1 - x0, 1), round(y1 - y0, 1)], "sumo_version": sumo_version(),
                     "import_time_s": round(time.perf_counter() - t0, 3)})
        write_text(meta_file, json.dumps(meta, indent=2) + "\n")
        return ImportResult(name, out, meta_file, meta)
    guess = guess_tls or r.guess_tls
    common = dict(name=name, out_dir=out_dir, lefthand=lefthand or r.lefthand, keep_tls=keep_tls or r.keep_tls,
                  timeout_s=timeout_s, max_mb=max_mb, typemaps=tuple(r.typemaps) + tuple(typemaps),
                  extra_options=r.netconvert_args, recipe=str(r.path),
                  margin_m=r.margin_m if margin_m is None else margin_m, buildings=buildings, guess_tls=guess,
                  guess_threshold_mps=guess_threshold_mps if guess_threshold_mps is not None
                  else r.tls_guess_threshold_mps)
    if r.file is not None:
        src = find_osm_file(r.file, recipe=str(r.path))
        try:
            return import_osm(src, crop=crop or r.crop, **common)
        except UserError as exc:  # a corrupt or unusable file: name the recipe and its key as well
            if exc.file != str(src) or exc.key is not None:
                raise
            raise UserError(f"{src}: {exc.message}", file=str(r.path), key="source.file") from None
    return import_osm(bbox=r.bbox, crop=crop or r.crop, overpass_url=overpass_url or r.overpass_url, **common)


__all__ = ["Recipe", "import_recipe", "load_recipe"]
