"""The package's layers: lower layers never import higher ones; rerun, SQL and libsumo stay in their place.

Every module of ``cosim/`` is parsed (not imported) and every import it makes, at module level or
inside a function, is checked against the layer order below (the README's Layout section).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "cosim"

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
    got = violations(source, rel)
    if expect is None:
        assert got == []
    else:
        assert got and all(expect in g for g in got), got
