"""Shared fixtures: a private network cache per test session, and the real lab-grid network."""

from __future__ import annotations

import math
import os

import pytest


def pytest_configure(config):
    """Ctrl-C tests need SIGINT to be deliverable. A shell without job control starts a background command
    (``cmd &``, ``nohup cmd &`` in a script) with SIGINT ignored, Python then keeps it ignored, and every process
    the tests start inherits that: the SIGINT tests would wait out their timeouts (a CI run launched that way
    spent a minute per trial of test_repeated_sigint_during_trials_never_crashes). Give such a run Python's
    default handler; its children then start with SIGINT at its default action."""
    import signal

    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


# pytest-xdist already runs one worker per core: a worker's trials use one thread each, as sweep workers do
# (with two workers of two threads on two cores, the idle threads' spinning slowed some tests 7x). Tests of
# the thread count set it themselves (COSIM_THREADS, numba.set_num_threads).
if os.environ.get("PYTEST_XDIST_WORKER") and not os.environ.get("COSIM_THREADS"):
    os.environ["COSIM_THREADS"] = "1"


@pytest.fixture(scope="session", autouse=True)
def cosim_cache(tmp_path_factory):
    """Point COSIM_CACHE at a fresh folder, so a stale user cache can never hide a broken build."""
    folder = tmp_path_factory.mktemp("cosim-cache")
    old = os.environ.get("COSIM_CACHE")
    os.environ["COSIM_CACHE"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("COSIM_CACHE", None)
    else:
        os.environ["COSIM_CACHE"] = old


@pytest.fixture(scope="session")
def lab_net(cosim_cache):
    from cosim.world.cache import resolve_network
    from cosim.world.network import load_network

    return load_network(resolve_network("lab_grid"))


@pytest.fixture(scope="session", autouse=True)
def _split_the_first_compile(lab_net):
    """On a fresh clone (numba's cache empty) both pytest-xdist workers begin with the engine's start-up compile, the
    same kernels side by side (about 28 s each at one thread), and later one of them compiles, alone, the kernels
    the start-up leaves out: the belief worker's, the eig planner's and the buildings' (about 45 s,
    test_warmup_compiles_the_kernels). The second worker compiles those first, before its first test, while the
    first compiles the start-up's; each then finds in numba's cache what the other compiled. (Compiling the
    start-up's kernels in the reverse order there, 3a99b95, did not help: both workers still met in the filters'
    kernels, which are most of it.) With a warm cache this only loads the kernels, in about a second."""
    if os.environ.get("PYTEST_XDIST_WORKER") != "gw1":
        return
    from cosim.belief import worker
    from cosim.planning import eig
    from cosim.world import buildings

    worker.compile_kernels(lab_net)
    eig.compile_kernels(lab_net)
    buildings.compile_kernels(lab_net)


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: the sample cities that ship with the repository (networks/osm/, ODbL): every city test reads them from here
SAMPLE_OSM = os.path.join(REPO, "networks", "osm")


def _recipe(name: str):
    from pathlib import Path

    from cosim.osm import import_recipe

    return import_recipe(Path(REPO) / "networks" / f"{name}.toml")


@pytest.fixture(scope="session")
def aguascalientes_centro(cosim_cache):
    """The Aguascalientes stand-in (networks/aguascalientes_centro.toml), imported once per session."""
    return _recipe("aguascalientes_centro")


@pytest.fixture(scope="session")
def aguascalientes_downtown(cosim_cache):
    """The downtown city (800 x 500 m search area + 150 m margin, same extract), imported once per session."""
    return _recipe("aguascalientes_downtown")


@pytest.fixture(scope="session")
def aguascalientes_full(cosim_cache):
    """The whole Aguascalientes extract (networks/aguascalientes_full.toml), imported once per session."""
    return _recipe("aguascalientes_full")


def _import_osm_file(cosim_cache, name: str, **kw):
    from cosim.osm import import_osm

    return import_osm(os.path.join(SAMPLE_OSM, f"{name}.osm.xml.gz"), name=name, **kw)


@pytest.fixture(scope="session")
def west_oakland(cosim_cache):
    """The tiny West Oakland extract, imported once per session (a real, geo-referenced net)."""
    return _import_osm_file(cosim_cache, "west_oakland", buildings=False)


@pytest.fixture(scope="session")
def monaco(cosim_cache):
    """Monaco with its buildings (networks/monaco.toml), imported once per session."""
    return _recipe("monaco")


@pytest.fixture(scope="session")
def dallas_signals(cosim_cache):
    """Downtown Dallas offline with netconvert's guessed traffic lights (networks/dallas_downtown_signals.toml)."""
    return _recipe("dallas_downtown_signals")


def layout_problems(fig, *, min_pt: float = 8.0, min_fill: tuple[float, float] = (0.75, 0.5)) -> list[str]:
    """What a figure does wrong once saved as cosim saves figures (``bbox_inches="tight"``), measured with
    matplotlib's renderer: visible text under ``min_pt`` points; an artist that its axes clip (its window
    extent leaves the axes box); axes that together span less than ``min_fill`` (width, height) of the
    saved canvas. Empty when the layout is right."""
    import matplotlib.lines
    import matplotlib.text
    from matplotlib.transforms import Bbox

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    tight = fig.get_tightbbox(r)  # inches: the saved canvas
    canvas = Bbox.from_extents(*(v * fig.dpi for v in tight.extents))
    found = []
    for t in fig.findobj(matplotlib.text.Text):
        if t.get_visible() and t.get_text().strip() and t.get_fontsize() < min_pt - 1e-9:
            found.append(f"text {t.get_text()[:40]!r} is {t.get_fontsize():g} pt")
    for ax in fig.axes:
        box = ax.bbox
        for a in ax.get_children():
            if not (a.get_visible() and a.get_clip_on() and a.get_clip_box() is not None) or \
                    a in (ax.patch, *ax.spines.values()):
                continue
            if isinstance(a, matplotlib.text.Text) or not hasattr(a, "get_window_extent"):
                continue
            if isinstance(a, matplotlib.lines.Line2D) and len(a.get_xydata()) == 0:
                continue  # an empty line (a box plot's fliers) has an extent around the origin
            ext = a.get_window_extent(r)
            if ext.width <= 0 and ext.height <= 0 or not all(map(math.isfinite, ext.extents)):
                continue
            if ext.x0 < box.x0 - 1 or ext.x1 > box.x1 + 1 or ext.y0 < box.y0 - 1 or ext.y1 > box.y1 + 1:
                found.append(f"{type(a).__name__} {a.get_label()!r} is clipped by its axes")
    union = Bbox.union([ax.bbox for ax in fig.axes])
    w, h = union.width / canvas.width, union.height / canvas.height
    if w < min_fill[0] or h < min_fill[1]:
        found.append(f"the axes span {w:.0%} x {h:.0%} of the canvas (want >= {min_fill[0]:.0%} x {min_fill[1]:.0%})")
    return found


@pytest.fixture
def figure_layout():
    """:func:`layout_problems`, for the figure tests."""
    return layout_problems


@pytest.fixture(scope="session")
def fork_net(tmp_path_factory):
    """A hand-made net (netconvert) where the turn in -> fast1 lies on the only fast way east.

    From ``in`` (A -> W, 500 m) a car may take ``fast1`` (30 m/s, on to ``fast2`` and E: 8 s), ``slow``
    (straight to E, 200 m at 3 m/s: 67 s), ``out`` (the U-turn) or ``spur`` (1 km north); ``back``
    (E -> W) and ``east``/``west`` (E <-> B, 700 m) close the loops. Every connection into ``spur`` is
    closed to passenger cars (``disallow``): our network keeps ``spur`` (its lanes allow cars), but
    SUMO's router can reach it from nowhere.
    """
    import subprocess

    from cosim.world.cache import sumo_binary
    from cosim.world.network import load_network

    d = tmp_path_factory.mktemp("fork-net")
    nodes = {"A": (-400, 0), "W": (100, 0), "F": (200, 60), "E": (300, 0), "B": (1000, 0), "D": (100, 1000)}
    (d / "n.nod.xml").write_text("<nodes>\n" + "".join(
        f'  <node id="{n}" x="{x}" y="{y}"/>\n' for n, (x, y) in nodes.items()) + "</nodes>\n")
    edges = [("in", "A", "W", 13.9), ("out", "W", "A", 13.9), ("fast1", "W", "F", 30), ("fast2", "F", "E", 30),
             ("slow", "W", "E", 3), ("back", "E", "W", 13.9), ("east", "E", "B", 13.9), ("west", "B", "E", 13.9),
             ("spur", "W", "D", 13.9), ("spur_back", "D", "W", 13.9)]
    (d / "n.edg.xml").write_text("<edges>\n" + "".join(
        f'  <edge id="{e}" from="{a}" to="{b}" speed="{v}"/>\n' for e, a, b, v in edges) + "</edges>\n")
    # explicit connections at W (netconvert then makes no others there); those into spur are closed to cars
    closed = {"spur": ' disallow="passenger"'}
    (d / "n.con.xml").write_text("<connections>\n" + "".join(
        f'  <connection from="{f}" to="{t}" fromLane="0" toLane="0"{closed.get(t, "")}/>\n'
        for f in ("in", "back", "spur_back") for t in ("out", "fast1", "slow", "spur")) + "</connections>\n")
    out = d / "fork.net.xml"
    subprocess.run([sumo_binary("netconvert"), "-n", str(d / "n.nod.xml"), "-e", str(d / "n.edg.xml"),
                    "-x", str(d / "n.con.xml"), "-o", str(out)], check=True, capture_output=True)
    return load_network(out)
