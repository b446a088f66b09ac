"""Import OpenStreetMap data into a clean, drivable SUMO network: the steps in order.

:func:`import_osm` runs the pipeline (see ``docs/import.md`` for the reasons behind each choice):

1. **Source** (:mod:`cosim.osm.source`): a local OSM XML file, or a bounding box downloaded from
   an Overpass API endpoint.
2. **Prepare** (:mod:`cosim.osm.prepare`): keep the ``highway=*`` ways, their nodes and the turn
   restrictions, optionally crop, drop the traffic-signal tags; malformed input is a
   :class:`UserError` before netconvert runs.
3. **Convert** (:mod:`cosim.osm.convert`) with SUMO's ``netconvert``.
4. **Keep the largest strongly connected component** of the edge successor graph (the same
   definition as :func:`cosim.world.network.load_network`): netconvert can only keep weakly connected
   components, so we compute the component in Python and run netconvert again on its own output
   with ``--keep-edges.input-file`` until nothing is dropped.
5. **Write** ``NAME.meta.json`` (source, bbox, options, counts, edge length stats, SUMO version)
   and then ``NAME.net.xml`` (renamed into place from a work folder beside it), so that a reader
   that sees the net also sees its meta.

Recipes (``networks/NAME.toml``) feed this pipeline from :mod:`cosim.osm.recipe`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from cosim import __version__
from cosim.common.atomic import prepare_parent, write_text
from cosim.common.errors import UserError
from cosim.osm.convert import TLS_GUESS_THRESHOLD_MPS, net_counts, netconvert_options, run_netconvert, sumo_version
from cosim.osm.prepare import DEFAULT_TYPEMAPS, BBox, drivable_highways, prepare_osm, typemap_path
from cosim.osm.source import ATTRIBUTION, DEFAULT_OVERPASS_URL, download_overpass, overpass_query
from cosim.world.cache import network_path, sumo_binary


@dataclass
class ImportResult:
    name: str
    net_path: Path
    meta_path: Path
    meta: dict = field(default_factory=dict)

    def summary(self) -> str:
        """One paragraph for the CLI: name, path, counts, size, time."""
        m = self.meta
        c = m.get("counts", {})
        ln = m.get("edge_length_m", {})
        ext = m.get("extent_m") or [0.0, 0.0]
        dropped = m.get("scc", {}).get("dropped_edges", 0)
        tls = tls_summary(m)
        text = (f"Imported network {self.name!r} into {self.net_path}: {c.get('edges')} edges, "
                f"{c.get('junctions')} junctions, {ln.get('total', 0) / 1000:.1f} km of road "
                f"(median edge {ln.get('median', 0):.0f} m), {ext[0]:.0f} x {ext[1]:.0f} m; "
                f"{dropped} edges outside the largest strongly connected part removed; "
                f"{c.get('traffic_lights', 0)} traffic lights ({tls}); "
                f"{m.get('import_time_s', 0):.1f} s with SUMO {m.get('sumo_version')}.")
        if m.get("attribution"):
            text += f" {m['attribution']}."
        return text


def tls_summary(meta: dict) -> str:
    """How an import's traffic lights came about, for its summary: discarded, kept from OSM, guessed."""
    keep, guess = bool(meta.get("keep_tls")), bool(meta.get("guess_tls"))
    if not guess:
        return "kept from OSM" if keep else "discarded"
    how = f"guessed by netconvert's --tls.guess, threshold {meta.get('tls_guess_threshold_mps', 0):.1f} m/s"
    return f"OSM's kept, the others {how}" if keep else f"{how}; OSM's discarded"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def meta_path(net: Path) -> Path:
    return net.with_name(net.name[: -len(".net.xml")] + ".meta.json")


def output_path(name: str, out_dir: str | os.PathLike | None) -> Path:
    default = network_path(name)  # validates the name
    if out_dir is None:
        return default
    d = Path(out_dir).expanduser()
    if d.exists() and not d.is_dir():
        raise UserError("is a file, expected an output folder", file=str(d), key="--out")
    return d / default.name


def import_osm(osm: str | os.PathLike | None = None, *, name: str, bbox: BBox | None = None,
               crop: BBox | None = None, out_dir: str | os.PathLike | None = None, lefthand: bool = False,
               keep_tls: bool = False, overpass_url: str | None = None, timeout_s: float = 120.0,
               max_mb: float = 64.0, typemaps: tuple[str, ...] | list[str] = DEFAULT_TYPEMAPS,
               extra_options: tuple[str, ...] | list[str] = (), recipe: str | None = None,
               margin_m: float = 0.0, buildings: bool = True, guess_tls: bool = False,
               guess_threshold_mps: float | None = None) -> ImportResult:
    """Import a local OSM file (``osm``, optionally cropped to ``crop``) or download ``bbox``.

    With ``margin_m > 0`` the crop (or download) box is the *search area*: the network is built over
    the box grown by ``margin_m`` on every side, so one-way streets cut at the box's border can close
    their loops through the margin and stay in the strongly connected part; the search area is
    recorded in the meta (``search_area``: the box in degrees and in network metres, and the edges
    and length inside it), where :func:`cosim.world.network.load_network` finds it.

    Traffic lights: none by default; ``keep_tls`` keeps OSM's signals; ``guess_tls`` has netconvert guess lights
    at large junctions from the road layout (``--tls.guess``, ``guess_threshold_mps`` its threshold: the sum of
    lanes x speed limit over a junction's incoming edges; default netconvert's 69.44 m/s), for extracts without
    signal tags; both together keep OSM's and guess the rest (:mod:`cosim.osm.convert`).

    Writes ``NAME.net.xml``, ``NAME.meta.json`` and (unless ``buildings=False``) ``NAME.buildings.npz`` —
    footprints, heights and tunnel edges, :mod:`cosim.osm.buildings` — into ``out_dir`` (default: the
    cache's networks folder). Nothing is left in ``out_dir`` but these files, whatever fails.
    """
    t0 = time.perf_counter()
    if (osm is None) == (bbox is None):
        raise UserError("give exactly one source: an OSM file or a bbox to download", key="--osm/--bbox")
    if max_mb <= 0:
        raise UserError(f"must be positive, got {max_mb:g}", key="--max-mb")
    if timeout_s <= 0:
        raise UserError(f"must be positive, got {timeout_s:g}", key="--timeout")
    net_path = output_path(name, out_dir)
    src_path = None
    if osm is not None:
        src_path = Path(osm).expanduser()
        if not src_path.is_file():
            raise UserError("OSM file not found", file=str(src_path), key="--osm")
    elif crop is None:
        crop = bbox
    if margin_m < 0 or not math.isfinite(margin_m):
        raise UserError(f"must be a finite number >= 0, got {margin_m:g}", key="--margin")
    search = None
    if margin_m > 0:
        if crop is None:
            raise UserError("a margin needs a crop or bbox: the box is the search area", key="--margin")
        search, crop = crop, crop.grown(margin_m)
        if bbox is not None:
            bbox = crop
    typemaps = tuple(typemaps)
    type_files = [str(typemap_path(t)) for t in typemaps]
    drivable = drivable_highways(typemaps)
    if guess_threshold_mps is not None:
        if not guess_tls:
            raise UserError("a traffic-light threshold needs --guess-tls", key="--tls-threshold")
        if not (math.isfinite(guess_threshold_mps) and guess_threshold_mps >= 0):
            raise UserError(f"must be a speed sum >= 0 in m/s, got {guess_threshold_mps:g}", key="--tls-threshold")
    options = netconvert_options(keep_tls=keep_tls, lefthand=lefthand, guess_tls=guess_tls,
                                 guess_threshold_mps=guess_threshold_mps, extra=extra_options)
    nc = sumo_binary("netconvert")
    prepare_parent(net_path, key="--out")
    work = Path(tempfile.mkdtemp(prefix=f".{name}.import-", dir=net_path.parent))
    runs: list[float] = []  # netconvert wall times
    try:
        if src_path is None:
            src_path = work / "download.osm.xml"
            url = overpass_url or DEFAULT_OVERPASS_URL
            nbytes = download_overpass(bbox, src_path, url=url, timeout_s=timeout_s, max_bytes=int(max_mb * 1e6),
                                       drivable=drivable)
            source = {"kind": "overpass", "url": url, "bbox": bbox.as_list(), "bytes": nbytes,
                      "query": overpass_query(bbox, drivable, server_timeout_s=max(1, int(timeout_s)),
                                              max_bytes=int(max_mb * 1e6)),
                      "downloaded_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        else:
            source = {"kind": "file", "path": str(src_path.resolve()), "bytes": src_path.stat().st_size}
        source["sha256"] = _sha256(src_path)
        prepared_osm = work / "input.osm.xml"
        prep = prepare_osm(src_path, prepared_osm, crop=crop, keep_tls=keep_tls, drivable=drivable)

        current = work / "pass1.net.xml"
        runs.append(run_netconvert([nc, "--osm-files", str(prepared_osm), "--type-files", ",".join(type_files),
                                     "--output-file", str(current), *options], work / "pass1.log",
                                    what=str(src_path if source["kind"] == "file" else "the download")))
        # keep the largest strongly connected part; repeat: removing edges can split the rest
        from cosim.world.network import load_network

        dropped_total = 0
        passes = 1
        for _ in range(5):
            n_edges, n_junctions, tls = net_counts(current) if current.exists() else (0, 0, [])
            if n_edges == 0:
                raise UserError("no drivable roads survived netconvert (passenger edges only)", file=str(src_path))
            try:
                net = load_network(current)
            except UserError as exc:
                raise UserError(f"imported network is unusable: {exc.message}", file=str(src_path)) from None
            extra_tls = tls if not (keep_tls or guess_tls) else []
            if n_edges == net.n_edges and not extra_tls:
                break
            dropped_total += n_edges - net.n_edges
            keep_file = work / f"keep{passes}.txt"
            keep_file.write_text("\n".join(sorted(net.edge_ids)) + "\n", encoding="utf-8")
            nxt = work / f"pass{passes + 1}.net.xml"
            args = [nc, "--sumo-net-file", str(current), "--keep-edges.input-file", str(keep_file),
                    "--output-file", str(nxt), "--geometry.remove", "--no-turnarounds.except-deadend",
                    "--output.street-names"]
            if lefthand:
                args.append("--lefthand")
            if extra_tls:
                args += ["--tls.unset", ",".join(sorted(extra_tls))]
            runs.append(run_netconvert(args, work / f"pass{passes + 1}.log", what="the strongly connected part"))
            current = nxt
            passes += 1
        else:
            raise UserError("the largest strongly connected part did not settle after 5 netconvert passes",
                            file=str(src_path))

        import numpy as np

        lengths = net.length
        x0, y0, x1, y1 = net.bbox
        meta = {
            "name": name,
            "recipe": recipe,
            "source": source,
            "crop_bbox": crop.as_list() if crop else None,
            "search_area": _search_area(net, search, margin_m) if search is not None else None,
            "crop_size_m": [round(v, 1) for v in crop.size_m()] if crop else None,
            "keep_tls": keep_tls,
            "guess_tls": guess_tls,
            "tls_guess_threshold_mps": (TLS_GUESS_THRESHOLD_MPS if guess_threshold_mps is None
                                        else float(guess_threshold_mps)) if guess_tls else None,
            "lefthand": lefthand,
            "typemaps": list(typemaps),
            "netconvert_options": options,
            "prepared": {"nodes": prep.nodes, "ways": prep.ways, "drivable_ways": prep.drivable_ways,
                         "restriction_relations": prep.relations, "signal_tags_removed": prep.signals_removed},
            "counts": {"edges": n_edges, "junctions": n_junctions, "traffic_lights": len(tls)},
            "scc": {"dropped_edges": dropped_total, "netconvert_passes": passes},
            "edge_length_m": {"min": round(float(lengths.min()), 2), "median": round(float(np.median(lengths)), 2),
                              "mean": round(float(lengths.mean()), 2), "max": round(float(lengths.max()), 2),
                              "total": round(float(lengths.sum()), 1)},
            "extent_m": [round(x1 - x0, 1), round(y1 - y0, 1)],
            "proj": net.proj,
            "sumo_version": sumo_version(),
            "cosim_version": __version__,
            "netconvert_time_s": round(sum(runs), 3),
            "attribution": ATTRIBUTION,
        }
        from cosim.world.buildings import buildings_path

        bfile = None
        if buildings:
            from cosim.osm.buildings import extract_buildings, write_buildings

            arrays, bcounts = extract_buildings(src_path, net, crop)
            bfile = write_buildings(work / "buildings.npz", arrays)
            meta["buildings"] = {"file": buildings_path(net_path).name, **bcounts}
        else:
            meta["buildings"] = None
        meta["import_time_s"] = round(time.perf_counter() - t0, 3)
        # meta first: a reader that sees the net also sees its meta
        meta_file = write_text(meta_path(net_path), json.dumps(meta, indent=2) + "\n")
        if bfile is not None:
            os.replace(bfile, buildings_path(net_path))
        else:
            buildings_path(net_path).unlink(missing_ok=True)  # an older import's buildings do not fit this net
        os.replace(current, net_path)  # same folder: an atomic rename
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return ImportResult(name, net_path, meta_file, meta)


def _search_area(net, box: BBox, margin_m: float) -> dict:
    """The search area's record in the meta: the box in degrees and network metres, what lies inside."""
    from cosim.world.network import area_mask

    xs, ys = net.lonlat_to_xy([box.west, box.east, box.west, box.east], [box.south, box.south, box.north, box.north])
    xy = [float(min(xs)), float(min(ys)), float(max(xs)), float(max(ys))]
    inside = area_mask(net, xy)
    return {"bbox": box.as_list(), "bbox_xy": [round(v, 3) for v in xy], "margin_m": float(margin_m),
            "size_m": [round(v, 1) for v in box.size_m()], "edges_inside": int(inside.sum()),
            "length_inside_m": round(float(net.length[inside].sum()), 1), "edges_total": int(net.n_edges),
            "length_total_m": round(float(net.length.sum()), 1), "rule": "an edge is inside when its midpoint is"}


__all__ = ["ImportResult", "import_osm", "tls_summary"]
