"""The package's layers: lower layers never import higher ones; rerun, SQL and libsumo stay in their place.

Every module of ``cosim/`` is parsed (not imported) and every import it makes, at module level or
inside a function, is checked against the layer order below (the README's Layout section). The scripts in
``tools/`` go through the library: no SQL and no ``sys.path`` edits (the package is installed). The report
package, the results store and the study tools import no private name (``_x``) from another module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cosim"
TOOLS = ROOT / "tools"

#: lowest first; a module may import its own layer and the layers before it
LAYERS = ("common", "world", "agents", "belief", "planning", "config", "osm", "engine", "env", "viz", "study",
          "report", "cli")
#: third-party modules that only one place may import
ONLY_IN = {"rerun": ("viz",), "sqlite3": ("study/store.py",), "libsumo": ("world/traffic.py",)}


def imports_of(source: str, module: str) -> list[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``source`` (module ``cosim.a.b``)."""
    out = []
    pkg_parts = module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg_parts[:len(pkg_parts) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            if node.module is None or name == "cosim":  # from cosim import engine: each name is a module
                out += [(node.lineno, f"{name}.{a.name}") for a in node.names]
    return out


def layer_of(name: str) -> str | None:
    parts = name.split(".")
    if parts[0] != "cosim" or len(parts) < 2:
        return None
    return parts[1] if parts[1] in LAYERS else None


def violations(source: str, rel: str) -> list[str]:
    """What module ``rel`` (a path under cosim/) imports against the rules."""
    module = "cosim." + rel[:-3].replace("/", ".").removesuffix(".__init__")
    own = rel.split("/")[0]
    found = []
    for line, name in imports_of(source, module):
        layer = layer_of(name)
        if own in LAYERS and layer is not None and layer != own and LAYERS.index(layer) > LAYERS.index(own):
            found.append(f"cosim/{rel}:{line} ({own}) imports {name} ({layer}, a higher layer)")
        top = name.split(".")[0]
        if top in ONLY_IN and not any(rel == p or rel.startswith(p + "/") for p in ONLY_IN[top]):
            found.append(f"cosim/{rel}:{line} imports {top}, which only {', '.join(ONLY_IN[top])} may")
    if rel != "study/store.py":  # SQL: only the results store talks to the database
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Attribute) and node.attr in ("execute", "executemany", "executescript", "conn"):
                found.append(f"cosim/{rel}:{node.lineno} uses .{node.attr} (SQL belongs in study/store.py)")
    return found


def modules() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_module_lives_in_a_layer():
    stray = [str(p.relative_to(PKG)) for p in modules() if p.parent == PKG and p.name != "__init__.py"]
    assert not stray, f"modules outside the layer folders: {stray}"
    folders = sorted(p.name for p in PKG.iterdir() if p.is_dir() and p.name != "__pycache__")
    assert folders == sorted(LAYERS)


def test_no_layer_imports_a_higher_one_and_rerun_sql_libsumo_stay_in_place():
    found = []
    for p in modules():
        rel = p.relative_to(PKG).as_posix()
        if rel == "__init__.py":
            continue  # the package's face imports its public names lazily, from every layer
        found += violations(p.read_text(encoding="utf-8"), rel)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("rel, source, expect", [
    ("world/network.py", "from cosim.engine import Simulation\n", "a higher layer"),
    ("belief/rules.py", "def f():\n    from ..planning import base\n", "a higher layer"),
    ("engine/simulation.py", "import rerun as rr\n", "only viz"),
    ("report/estimators.py", "import sqlite3\n", "only study/store.py"),
    ("agents/uav.py", "from cosim import engine\n", "a higher layer"),
    ("study/sweep.py", "n = store.conn.execute('SELECT 1')\n", "SQL belongs"),
    ("engine/simulation.py", "from cosim.world.traffic import Traffic\nimport numpy\n", None),
])
def test_the_check_catches_what_it_should(rel, source, expect):
    assert_catches(violations(source, rel), expect)


def assert_catches(got: list[str], expect: str | None) -> None:
    """A check found nothing (``expect`` None), or only findings that say ``expect``."""
    if expect is None:
        assert got == []
    else:
        assert got and all(expect in g for g in got), got


# ---------------------------------------------------------------------- tools/ and private names
#: tools allowed to edit sys.path, with how many places each may do it (none: the package is installed, and a
#: tool loads a module beside it with importlib, as tools/bench.py does reference_filter.py)
SYS_PATH_EXCEPTIONS: dict[str, int] = {}
#: the modules held to "no private name imported from another module": the whole package and every tool
NO_PRIVATE_IMPORTS = ([p.relative_to(ROOT).as_posix() for p in sorted(PKG.rglob("*.py")) if "__pycache__" not in p.parts]
                      + [p.relative_to(ROOT).as_posix() for p in sorted(TOOLS.glob("*.py"))])


def tool_violations(source: str, rel: str) -> list[str]:
    """SQL (sqlite3, ``.execute``) and ``sys.path`` edits in the script ``rel`` (a path like tools/x.py)."""
    found, sys_path = [], []
    for node in ast.walk(ast.parse(source)):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        if any(n.split(".")[0] == "sqlite3" for n in names):
            found.append(f"{rel}:{node.lineno} imports sqlite3 (SQL belongs in cosim/study/store.py)")
        if isinstance(node, ast.Attribute) and node.attr in ("execute", "executemany", "executescript"):
            found.append(f"{rel}:{node.lineno} calls .{node.attr} (SQL belongs in cosim/study/store.py)")
        if (isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name)
                and node.value.id == "sys"):
            sys_path.append(node.lineno)
    if len(sys_path) > SYS_PATH_EXCEPTIONS.get(rel, 0):
        found += [f"{rel}:{line} edits sys.path (the package is installed: import cosim)" for line in sys_path]
    return found


def private_imports(source: str, rel: str) -> list[str]:
    """Names beginning with ``_`` that ``rel`` imports from another module (``from m import _x``, ``import m._x``)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module != "__future__":
            mods = (node.module or "").split(".")
            found += [f"{rel}:{node.lineno} imports {a.name} from {'.' * node.level}{node.module or ''}"
                      for a in node.names if a.name.startswith("_") and not a.name.endswith("__")]
            if any(m.startswith("_") for m in mods):
                found.append(f"{rel}:{node.lineno} imports from the private module {node.module}")
        elif isinstance(node, ast.Import):
            found += [f"{rel}:{node.lineno} imports the private module {a.name}" for a in node.names
                      if any(m.startswith("_") for m in a.name.split("."))]
    return found


def test_tools_hold_no_sql_and_no_sys_path_edits():
    found = []
    for p in sorted(TOOLS.glob("*.py")):
        rel = p.relative_to(ROOT).as_posix()
        found += tool_violations(p.read_text(encoding="utf-8"), rel)
    assert not found, "\n".join(found)
    for rel, allowed in SYS_PATH_EXCEPTIONS.items():  # an exception that is no longer needed goes
        lines = [ln for ln in (ROOT / rel).read_text(encoding="utf-8").splitlines() if "sys.path" in ln]
        assert 0 < len(lines) <= allowed, f"{rel} no longer edits sys.path: remove it from SYS_PATH_EXCEPTIONS"


def test_no_module_or_tool_imports_a_private_name_from_another():
    found = []
    for rel in NO_PRIVATE_IMPORTS:
        found += private_imports((ROOT / rel).read_text(encoding="utf-8"), rel)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("rel, source, expect", [
    ("tools/x.py", "import sqlite3\n", "imports sqlite3"),
    ("tools/x.py", "from sqlite3 import connect\n", "imports sqlite3"),
    ("tools/x.py", "rows = con.execute('SELECT 1')\n", "calls .execute"),
    ("tools/x.py", "import sys\nsys.path.insert(0, '.')\n", "edits sys.path"),
    ("tools/x.py", "import sys\nsys.path[:0] = ['.']\n", "edits sys.path"),
    ("tools/bench.py", "import sys\nsys.path.insert(0, '.')\n", "edits sys.path"),
    ("tools/x.py", "from cosim.study.store import ResultsStore\nimport cosim\n", None),
])
def test_the_tools_check_catches_what_it_should(rel, source, expect):
    assert_catches(tool_violations(source, rel), expect)


@pytest.mark.parametrize("source, expect", [
    ("from cosim.report.estimators import _ks_exp\n", "imports _ks_exp"),
    ("from .loading import load, _NAME_PATTERNS\n", "imports _NAME_PATTERNS"),
    ("from cosim.belief import _kernels\n", "imports _kernels"),
    ("import cosim.belief._kernels\n", "private module"),
    ("from cosim.belief._kernels import step\n", "private module"),
    ("from __future__ import annotations\nfrom cosim.report import load\n", None),
    ("from cosim import __version__\n", None),
])
def test_the_private_import_check_catches_what_it_should(source, expect):
    assert_catches(private_imports(source, "tools/x.py"), expect)


def concrete_components(source: str) -> list[str]:
    """The planner and fusion-rule classes (subclasses of the bases, not the bases) a module imports by name."""
    import importlib

    from cosim.belief.rules import FusionRule
    from cosim.planning.base import Planner

    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cosim."):
            mod = importlib.import_module(node.module)
            for a in node.names:
                obj = getattr(mod, a.name, None)
                if isinstance(obj, type) and ((issubclass(obj, Planner) and obj is not Planner)
                                              or (issubclass(obj, FusionRule) and obj is not FusionRule)):
                    found.append(f"line {node.lineno}: {a.name} from {node.module}")
    return found


def test_the_engine_imports_no_concrete_planner_or_fusion_rule():
    """The engine builds components through their registries (make_planner, make_fusion_rule) and talks to them
    through the base classes: it never names a concrete planner or rule."""
    found = []
    for p in sorted((PKG / "engine").glob("*.py")):
        found += [f"cosim/engine/{p.name}: {f}" for f in concrete_components(p.read_text(encoding="utf-8"))]
    assert not found, "\n".join(found)
    assert concrete_components("from cosim.belief.rules import Hellinger, FusionRule\n") == \
        ["line 1: Hellinger from cosim.belief.rules"]
    assert concrete_components("from cosim.planning import MIPlanner, make_planner\n") == \
        ["line 1: MIPlanner from cosim.planning"]


# ------------------------------------------------- underscore attributes, file sizes, the engine's imports
#: underscore attributes that are the public API of their own library: a namedtuple's methods, ``os._exit``
PUBLIC_UNDERSCORE = frozenset({"_asdict", "_replace", "_fields", "_make", "_field_defaults", "_exit"})
#: a module that reaches into a library's internals on purpose, and why (in its own docstring)
UNDERSCORE_EXCEPTIONS = {
    "common/kernel_cache.py": frozenset({"_locator_classes", "_SourceFileBackedLocatorMixin"}),  # numba's locators
}
#: the most lines a module of the package may have
MAX_LINES = 600


def own_names(tree: ast.AST) -> set[str]:
    """Every name a module defines: functions, classes, arguments, and names and attributes it assigns."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out.add(node.name)
        elif isinstance(node, ast.arg):
            out.add(node.arg)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            out.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            out.add(node.id)
    return out


def foreign_underscore_reads(source: str, rel: str) -> list[str]:
    """Where module ``rel`` reads ``obj._name`` of an object that is not its own: ``obj`` is not ``self`` or ``cls``
    and the module defines no ``_name`` itself (so it belongs to another module's object)."""
    tree = ast.parse(source)
    own = own_names(tree) | UNDERSCORE_EXCEPTIONS.get(rel, frozenset())
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.endswith("__")):
            continue
        if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
            continue
        if node.attr in own or node.attr in PUBLIC_UNDERSCORE:
            continue
        found.append(f"cosim/{rel}:{node.lineno} reads {ast.unparse(node)}")
    return found


def test_no_module_reads_another_modules_underscore_attributes():
    found = []
    for p in modules():
        found += foreign_underscore_reads(p.read_text(encoding="utf-8"), p.relative_to(PKG).as_posix())
    assert not found, "\n".join(found)


@pytest.mark.parametrize("source, expect", [
    ("def f(sim):\n    return sim._timers\n", "reads sim._timers"),
    ("x = bank.parts._sigma_sqrt(1.0)\n", "reads bank.parts._sigma_sqrt"),
    ("class A:\n    def f(self):\n        return self._x + other._y\n", "reads other._y"),
    ("class A:\n    def __init__(self):\n        self._x = 1\n    def f(self, o):\n        return o._x\n", None),
    ("p = t._replace(a=1)\nos._exit(2)\nv = a.__class__\n", None),
])
def test_the_underscore_check_catches_what_it_should(source, expect):
    assert_catches(foreign_underscore_reads(source, "engine/x.py"), expect)


def test_no_module_of_the_package_is_over_600_lines():
    long = {p.relative_to(ROOT).as_posix(): n for p in modules()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def package_imports(package: str = "engine") -> dict[str, set[str]]:
    """module -> the modules of ``cosim/PACKAGE`` it imports (every import: at module level, in functions, under
    TYPE_CHECKING)."""
    graph = {}
    for p in sorted((PKG / package).glob("*.py")):
        if p.name == "__init__.py":
            continue
        mod = f"cosim.{package}.{p.stem}"
        graph[mod] = {name for _, name in imports_of(p.read_text(encoding="utf-8"), mod)
                      if name.startswith(f"cosim.{package}.") and name != mod}
    return graph


def circle(graph: dict[str, set[str]]) -> list[str] | None:
    """A circle of imports in ``graph`` (as the list of modules around it), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n in graph and state.get(n) is None:
                found = visit(n)
                if found:
                    return found
        state[m] = 2
        path.pop()
        return None

    for m in sorted(graph):
        if state.get(m) is None:
            found = visit(m)
            if found:
                return found
    return None


@pytest.mark.parametrize("package", ["engine", "osm"])
def test_the_engine_and_the_osm_import_in_one_direction(package):
    """No circle among cosim/engine's modules, nor cosim/osm's (source once imported prepare, which named source's
    BBox under TYPE_CHECKING), counting type-only and function-level imports as arrows too."""
    found = circle(package_imports(package))
    assert found is None, f"{package} modules import each other in a circle: " + " -> ".join(found)
    assert circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert circle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
