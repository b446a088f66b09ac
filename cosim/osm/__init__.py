"""Importing OpenStreetMap cities into clean, drivable SUMO networks (``cosim import-osm``).

The pipeline, one module a step (see ``docs/import.md`` for the reasons behind each choice):

1. **Source** (:mod:`cosim.osm.source`): a local OSM XML file, or a bounding box downloaded from an
   Overpass API endpoint. Bounding boxes are ``south,west,north,east`` in degrees everywhere
   (:class:`~cosim.osm.prepare.BBox`).
2. **Prepare** (:mod:`cosim.osm.prepare`): stream the XML (plain, gzip or bzip2), keep the drivable
   ``highway=*`` ways, their nodes and the turn restrictions, optionally crop to a box, drop the
   traffic-signal tags; malformed input is a :class:`~cosim.common.errors.UserError` here.
3. **Netconvert** (:mod:`cosim.osm.convert`): SUMO's ``netconvert`` builds the network.
4. **Largest strongly connected part, meta** (:mod:`cosim.osm.pipeline`, :func:`import_osm`):
   netconvert runs again until only the largest strongly connected component is left, then
   ``NAME.meta.json`` and ``NAME.net.xml`` are written.

Network recipes (``networks/NAME.toml``) are read and built by :mod:`cosim.osm.recipe`; the sample cities they
import ship in ``networks/osm/`` beside them (:func:`sample_osm_dir`).
"""

from __future__ import annotations

from cosim.osm.convert import strip_header
from cosim.osm.pipeline import ImportResult, import_osm
from cosim.osm.prepare import BBox, parse_bbox, prepare_osm
from cosim.osm.recipe import Recipe, import_recipe, load_recipe
from cosim.osm.source import (ATTRIBUTION, DEFAULT_OVERPASS_URL, download_overpass, find_osm_file, osm_search_path,
                              sample_osm_dir)

__all__ = [
    "ATTRIBUTION", "BBox", "DEFAULT_OVERPASS_URL", "ImportResult", "Recipe", "download_overpass", "find_osm_file",
    "import_osm", "import_recipe", "load_recipe", "osm_search_path", "parse_bbox", "prepare_osm", "sample_osm_dir",
    "strip_header",
]
