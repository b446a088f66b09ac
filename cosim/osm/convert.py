"""Step 3 of the OSM import: SUMO's ``netconvert`` turns the prepared OSM file into a network.

netconvert runs with an argument list, never a shell string (:func:`run_netconvert`): passenger
edges only, geometry nodes removed, junction clusters joined, isolated edges removed, U-turns only
at dead ends, SUMO's OSM typemap (:func:`netconvert_options`). :mod:`cosim.osm.pipeline` runs it
again on its own output to keep the largest strongly connected part. Also here: the counts of a
``.net.xml`` (:func:`net_counts`), SUMO's version and :func:`strip_header` for comparing networks.
"""

from __future__ import annotations

import re
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from cosim.common.errors import UserError
from cosim.world.cache import sumo_binary

#: netconvert options for every OSM import (inputs, outputs, typemaps, TLS and --lefthand are added).
BASE_OPTIONS: tuple[str, ...] = (
    "--geometry.remove",  # nodes that only shape a road become geometry points
    "--roundabouts.guess",  # right of way inside roundabouts
    "--ramps.guess",  # acceleration lanes on motorway ramps (no-op in a grid)
    "--junctions.join",  # one junction per real crossing (OSM draws dual carriageways as 2-4 nodes)
    "--remove-edges.isolated",  # edges that connect to nothing
    "--keep-edges.by-vclass", "passenger",  # drivable roads only
    "--no-turnarounds.except-deadend",  # U-turns only where the road ends (incl. at a crop border)
    "--output.street-names",  # names for maps and logs
)
#: Traffic lights. Default: none at all (the paper's target never waits at a red light).
TLS_DISCARD: tuple[str, ...] = ("--tls.discard-loaded",)
#: With --keep-tls: SUMO's recommended OSM signal handling. ``--tls.guess-signals`` turns OSM's signal nodes
#: (``highway=traffic_signals``) that stand on every incoming road within 25 m of a junction into one light at
#: that junction; it needs node tags, so an extract without them (the Dallas file) gets no light from it.
TLS_KEEP: tuple[str, ...] = ("--tls.guess-signals", "--tls.discard-simple", "--tls.join")
#: With --guess-tls: netconvert guesses lights from the road layout alone. ``--tls.guess`` puts a light on
#: every junction not yet controlled and not a mere bend that has no edge faster than 79 km/h and a sum over
#: its incoming edges of (lanes x speed limit) of at least ``--tls.guess.threshold`` (netconvert's default
#: 69.44 m/s = 250 km/h); a guessed light at a junction without conflicting streams is removed again
#: (``NBNodeCont::guessTLs`` / ``recheckGuessedTLS`` in SUMO's source).
TLS_GUESS: tuple[str, ...] = ("--tls.guess",)
#: netconvert's default ``--tls.guess.threshold``, m/s
TLS_GUESS_THRESHOLD_MPS = 250 / 3.6


# --------------------------------------------------------------------------- netconvert
def run_netconvert(args: list[str], log: Path, *, timeout_s: float = 1800.0, what: str = "") -> float:
    """Run netconvert with an argument list; returns its wall time in seconds.

    A non-zero exit is a :class:`UserError` carrying netconvert's error lines.
    """
    t0 = time.perf_counter()
    with open(log, "wb") as fh:
        try:
            proc = subprocess.run(args, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise UserError(f"netconvert took longer than {timeout_s:g} s{' on ' + what if what else ''}") from None
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        text = log.read_text(encoding="utf-8", errors="replace")
        errors = [ln.strip() for ln in text.splitlines() if ln.startswith("Error")] or text.strip().splitlines()[-2:]
        msg = " | ".join(errors)[:400] or f"exit code {proc.returncode}"
        raise UserError(f"netconvert failed{' on ' + what if what else ''}: {msg}")
    return dt


def sumo_version() -> str:
    try:
        out = subprocess.run([sumo_binary("netconvert"), "--version"], capture_output=True, text=True, timeout=60)
        m = re.search(r"netconvert\s+(v?[\w.+-]+)", out.stdout)
        return m.group(1) if m else out.stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def netconvert_options(*, keep_tls: bool = False, lefthand: bool = False, guess_tls: bool = False,
                       guess_threshold_mps: float | None = None,
                       extra: tuple[str, ...] | list[str] = ()) -> list[str]:
    """The netconvert options of an OSM import, without input/output/typemap file names.

    ``keep_tls``: OSM's own signals (:data:`TLS_KEEP`), else none are loaded (:data:`TLS_DISCARD`);
    ``guess_tls``: netconvert guesses lights at large junctions as well (:data:`TLS_GUESS`), with
    ``guess_threshold_mps`` as ``--tls.guess.threshold`` (default: netconvert's).
    """
    opts = list(BASE_OPTIONS) + list(TLS_KEEP if keep_tls else TLS_DISCARD)
    if guess_tls:
        opts += list(TLS_GUESS)
        if guess_threshold_mps is not None:
            opts += ["--tls.guess.threshold", f"{guess_threshold_mps:g}"]
    if lefthand:
        opts.append("--lefthand")
    opts += list(extra)
    return opts


def net_counts(path: Path) -> tuple[int, int, list[str]]:
    """(non-internal edges, non-internal junctions, ids of traffic-light junctions) of a .net.xml."""
    edges = junctions = 0
    tls: list[str] = []
    for _, el in ET.iterparse(path, events=("end",)):
        if el.tag == "edge":
            if el.get("function") != "internal":
                edges += 1
            el.clear()
        elif el.tag == "junction":
            if el.get("type") != "internal":
                junctions += 1
            if el.get("type") in ("traffic_light", "traffic_light_unregulated", "traffic_light_right_on_red"):
                tls.append(el.get("id"))
            el.clear()
    return edges, junctions, tls


def strip_header(text: str) -> str:
    """A .net.xml without netconvert's leading comment (it carries a date and the input paths)."""
    return re.sub(r"<!--.*?-->", "", text, count=1, flags=re.S)


__all__ = ["BASE_OPTIONS", "TLS_DISCARD", "TLS_GUESS", "TLS_GUESS_THRESHOLD_MPS", "TLS_KEEP", "netconvert_options",
           "strip_header", "sumo_version"]
