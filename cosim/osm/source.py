"""Step 1 of the OSM import: where the OSM data comes from.

Either a local OSM XML file, or a bounding box **downloaded** from an Overpass API endpoint
(:func:`download_overpass`: timeout, size cap, partial download deleted). A recipe's
``source.file`` is looked up by :func:`find_osm_file` in the folders of :func:`osm_search_path`: beside
the recipe, in its ``osm/`` folder (the sample cities of ``networks/osm/``), then ``COSIM_OSM_PATH``.
Reading the file (plain, gzip or bzip2) is the next step, :mod:`cosim.osm.prepare`.

Bounding boxes are ``south,west,north,east`` in degrees everywhere (:class:`BBox`, :func:`parse_bbox`, defined
in :mod:`cosim.osm.prepare`, the lower module, which crops to them; re-exported here).
"""

from __future__ import annotations

import contextlib
import os
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from cosim import __version__
from cosim.common.errors import UserError
# BBox, parse_bbox and MAX_BBOX_DEG2 live in prepare (which crops to a box and imports nothing of this module);
# imported here for the download and re-exported under their old address
from cosim.osm.prepare import MAX_BBOX_DEG2, BBox, drivable_highways, parse_bbox

DEFAULT_OVERPASS_URL = "https://overpass-api.de/api/interpreter"
ATTRIBUTION = "Data © OpenStreetMap contributors, ODbL"
_CHUNK = 64 * 1024


# --------------------------------------------------------------------------- Overpass download
def overpass_query(bbox: BBox, drivable: frozenset[str] | None = None, *, server_timeout_s: int = 180,
                   max_bytes: int | None = None) -> str:
    """Overpass QL for the drivable highways in ``bbox``, their nodes and turn restrictions.

    The usual ``out body; >; out skel qt;`` recipe, except that the nodes are printed with ``body``
    rather than ``skel``: ``skel`` drops node tags, and netconvert needs ``highway=traffic_signals``
    for ``--keep-tls``.
    """
    drivable = drivable_highways() if drivable is None else drivable
    values = "|".join(sorted(drivable))
    settings = f"[out:xml][timeout:{int(server_timeout_s)}]"
    if max_bytes:
        settings += f"[maxsize:{int(max(max_bytes, 1 << 20))}]"
    return (f"{settings}[bbox:{bbox.overpass()}];\n"
            f'way["highway"~"^({values})$"]->.roads;\n'
            "(.roads; rel(bw.roads)[\"type\"~\"^restriction\"];);\n"
            "out body;\n>;\nout body qt;\n")


def download_overpass(bbox: BBox, dest: Path, *, url: str = DEFAULT_OVERPASS_URL, timeout_s: float = 120.0,
                      max_bytes: int = 64 << 20, drivable: frozenset[str] | None = None) -> int:
    """POST the query for ``bbox`` to ``url`` and stream the answer into ``dest``; returns bytes read.

    ``timeout_s`` bounds every socket operation and the whole transfer; more than ``max_bytes``
    stops the transfer. Every failure (unreachable host, HTTP error, HTML instead of XML, too large,
    too slow) is a :class:`UserError` and ``dest`` is deleted.
    """
    key = "--overpass-url"
    if not re.match(r"^https?://", url or ""):
        raise UserError(f"not an http(s) URL: {url!r}", key=key)
    query = overpass_query(bbox, drivable, server_timeout_s=max(1, int(timeout_s)), max_bytes=max_bytes)
    body = urllib.parse.urlencode({"data": query}).encode()
    req = urllib.request.Request(url, data=body, method="POST", headers={
        "User-Agent": f"cosim/{__version__} (OSM import)",
        "Content-Type": "application/x-www-form-urlencoded"})
    deadline = time.monotonic() + timeout_s
    mb = max_bytes / 1e6
    total = 0
    try:
        try:
            with urllib.request.urlopen(req, timeout=timeout_s) as resp, open(dest, "wb") as out:
                ctype = resp.headers.get("Content-Type", "")
                length = resp.headers.get("Content-Length")
                if length and length.isdigit() and int(length) > max_bytes:
                    raise UserError(f"Overpass answer too large ({int(length) / 1e6:.1f} MB > --max-mb {mb:g}); "
                                    "use a smaller bbox or raise --max-mb", key=key)
                first = b""
                while True:
                    if time.monotonic() > deadline:
                        raise TimeoutError
                    chunk = resp.read(_CHUNK)
                    if not chunk:
                        break
                    total += len(chunk)
                    if total > max_bytes:
                        raise UserError(f"Overpass answer exceeds --max-mb {mb:g} MB; use a smaller bbox "
                                        "or raise --max-mb", key=key)
                    if len(first) < 512:
                        first += chunk[:512]
                    out.write(chunk)
                head = first.lstrip()[:200].lower()
                if "html" in ctype.lower() or head.startswith((b"<!doctype html", b"<html")):
                    raise UserError(f"{url} answered with an HTML page, not OSM XML "
                                    f"({_html_title(first) or 'is it an Overpass API endpoint?'})", key=key)
                if total == 0:
                    raise UserError(f"{url} answered with an empty body", key=key)
        except urllib.error.HTTPError as exc:
            detail = ""
            with contextlib.suppress(Exception):
                detail = _html_title(exc.read(4096)) or ""
            raise UserError(f"Overpass request failed: HTTP {exc.code} {exc.reason} from {url}"
                            + (f" ({detail})" if detail else "")
                            + ("; the server is busy, retry later" if exc.code in (429, 502, 503, 504) else ""),
                            key=key) from None
        except (TimeoutError, OSError) as exc:  # socket.timeout is TimeoutError; URLError is an OSError
            reason = getattr(exc, "reason", exc)
            if isinstance(exc, TimeoutError) or isinstance(reason, TimeoutError) or "timed out" in str(reason):
                raise UserError(f"Overpass download timed out after {timeout_s:g} s ({url}); "
                                "retry, raise --timeout or use a smaller bbox", key=key) from None
            raise UserError(f"cannot reach the Overpass API at {url} ({reason}); offline? "
                            "import a local file instead: cosim import-osm --osm FILE --crop S,W,N,E",
                            key=key) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            dest.unlink()
        raise
    return total


def _html_title(data: bytes) -> str | None:
    m = re.search(rb"<title>(.*?)</title>", data or b"", re.I | re.S)
    if m:
        return m.group(1).decode("utf-8", "replace").strip()[:120]
    m = re.search(rb"<h1>(.*?)</h1>", data or b"", re.I | re.S)
    return m.group(1).decode("utf-8", "replace").strip()[:120] if m else None


# --------------------------------------------------------------------------- local OSM files (a recipe's source.file)
def repo_root() -> Path | None:
    """The repository root (the folder holding pyproject.toml), if cosim runs from a checkout."""
    root = Path(__file__).resolve().parents[2]  # cosim/osm/source.py -> the checkout
    return root if (root / "pyproject.toml").is_file() else None


def osm_search_path(recipe: str | os.PathLike | None = None) -> list[Path]:
    """Folders searched for a recipe's OSM file, in order.

    With ``recipe`` (a recipe file): its own folder, then that folder's ``osm/`` (the sample cities that ship
    in ``networks/osm/``); then the folders of ``COSIM_OSM_PATH`` (``os.pathsep``-separated), by default the
    current folder. Relative entries of ``COSIM_OSM_PATH`` are resolved against the repository root (when
    cosim runs from a checkout) and against the current folder.
    """
    out: list[Path] = []

    def add(c: Path) -> None:
        c = Path(os.path.normpath(c))
        if c not in out:
            out.append(c)

    if recipe is not None:
        here = Path(recipe).expanduser().resolve().parent
        add(here)
        add(here / "osm")
    env = os.environ.get("COSIM_OSM_PATH")
    entries = [e for e in env.split(os.pathsep) if e] if env else ["."]
    bases = [b for b in (repo_root(), Path.cwd()) if b is not None]
    for e in entries:
        p = Path(e).expanduser()
        for c in ([p] if p.is_absolute() else [b / p for b in bases]):
            add(c)
    return out


def sample_osm_dir() -> Path | None:
    """The repository's sample cities (``networks/osm/``), when cosim runs from a checkout."""
    root = repo_root()
    d = root / "networks" / "osm" if root is not None else None
    return d if d is not None and d.is_dir() else None


def find_osm_file(filename: str, *, recipe: str | None = None) -> Path:
    """A recipe's ``source.file``: an absolute path, or a name looked up in :func:`osm_search_path`."""
    p = Path(filename).expanduser()
    if p.is_absolute():
        if p.is_file():
            return p
        raise UserError(f"OSM file {filename} not found", file=recipe, key="source.file")
    folders = osm_search_path(recipe)
    for d in folders:
        if (d / p).is_file():
            return d / p
    raise UserError(f"OSM file {filename!r} not found in {os.pathsep.join(map(str, folders))} "
                    "(beside the recipe, in its osm/ folder, then COSIM_OSM_PATH; set COSIM_OSM_PATH to the folder "
                    "holding it)", file=recipe, key="source.file")


__all__ = [
    "ATTRIBUTION", "BBox", "DEFAULT_OVERPASS_URL", "MAX_BBOX_DEG2", "download_overpass", "find_osm_file",
    "osm_search_path", "overpass_query", "parse_bbox", "repo_root", "sample_osm_dir",
]
