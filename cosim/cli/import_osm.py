"""``cosim import-osm``: import an OpenStreetMap file, bounding box or recipe (:mod:`cosim.osm`)."""

from __future__ import annotations

import re
from pathlib import Path

from cosim.common.errors import UserError
from cosim.osm import import_osm, import_recipe, parse_bbox
from cosim.osm.prepare import DEFAULT_TYPEMAPS
from cosim.world.cache import network_path


def _default_name(args) -> str:
    if args.osm:
        base = Path(args.osm).name
        for suf in (".gz", ".bz2", ".xml", ".osm"):
            base = base.removesuffix(suf)
        base = re.sub(r"[^A-Za-z0-9_-]+", "_", base).strip("_")
        return base or "osm"
    return "bbox_" + re.sub(r"[^0-9]+", "_", args.bbox).strip("_")


def main_import(args) -> int:
    """``cosim import-osm``: import, then print one paragraph (name, path, counts, time)."""
    crop = parse_bbox(args.crop_bbox, key="--crop") if getattr(args, "crop_bbox", None) else None
    if args.name is not None:
        try:
            network_path(args.name)
        except UserError as exc:
            raise UserError(exc.message, key="--name") from None
    threshold = getattr(args, "tls_threshold", None)
    if threshold is not None and not getattr(args, "guess_tls", False):
        raise UserError("goes with --guess-tls", key="--tls-threshold")
    common = dict(out_dir=args.out, lefthand=args.lefthand, keep_tls=args.keep_tls, timeout_s=args.timeout,
                  max_mb=args.max_mb, buildings=not getattr(args, "no_buildings", False),
                  guess_tls=bool(getattr(args, "guess_tls", False)), guess_threshold_mps=threshold)
    extra_typemaps = tuple(getattr(args, "typemap", None) or ())
    margin = getattr(args, "margin", None)
    if args.recipe:
        res = import_recipe(args.recipe, name=args.name, crop=crop, overpass_url=args.overpass_url, margin_m=margin,
                            typemaps=extra_typemaps, **common)
    else:
        typemaps = DEFAULT_TYPEMAPS + extra_typemaps
        if args.osm:
            res = import_osm(args.osm, name=args.name or _default_name(args), crop=crop, margin_m=margin or 0.0,
                             typemaps=typemaps, **common)
        else:
            if crop is not None:
                raise UserError("goes with --osm or --recipe; --bbox already crops to its box", key="--crop")
            bbox = parse_bbox(args.bbox, key="--bbox")
            res = import_osm(bbox=bbox, name=args.name or _default_name(args), overpass_url=args.overpass_url,
                             margin_m=margin or 0.0, typemaps=typemaps, **common)
    print(res.summary())
    return 0
