"""The README and docs/api.md say nothing a release silently falsifies: no test counts, and any version of a
package they name is the installed one (a dated measurement belongs in docs/benchmarks.md with its version)."""

from __future__ import annotations

import re
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "docs" / "api.md"]

#: how the docs name a package -> its distribution
PACKAGES = {"rerun-sdk": "rerun-sdk", "rerun": "rerun-sdk", "libsumo": "libsumo", "sumo": "eclipse-sumo",
            "eclipse-sumo": "eclipse-sumo", "sumolib": "sumolib", "numpy": "numpy", "numba": "numba",
            "pyarrow": "pyarrow", "scipy": "scipy", "networkx": "networkx", "matplotlib": "matplotlib",
            "distributed": "distributed", "dask": "dask", "pettingzoo": "pettingzoo", "gymnasium": "gymnasium",
            "playwright": "playwright", "shapely": "shapely", "pyproj": "pyproj"}
VERSION = re.compile(r"\b(" + "|".join(sorted(map(re.escape, PACKAGES), key=len, reverse=True)) +
                     r")(?:\s+version)?\s+v?(\d+(?:\.(?:\d+|x))+)", re.IGNORECASE)
COUNT = re.compile(r"\b\d[\d,  ]*\s+(?:tests|test cases|skips|skipped tests)\b", re.IGNORECASE)


def versions_named(text: str) -> list[tuple[str, str]]:
    """(distribution, version) of every "NAME X.Y[.Z]" in ``text``."""
    return [(PACKAGES[m.group(1).lower()], m.group(2)) for m in VERSION.finditer(text)]


def test_the_check_finds_what_drifts():
    text = ("502 tests in 3 min; measured with rerun-sdk 0.46.1, libsumo 1.28 prints a notice; pyarrow 26.x; "
            "SUMO version 1.29.0; cosim run in 3 min")
    assert versions_named(text) == [("rerun-sdk", "0.46.1"), ("libsumo", "1.28"), ("pyarrow", "26.x"),
                                    ("eclipse-sumo", "1.29.0")]
    assert COUNT.findall(text) == ["502 tests"]
    assert not versions_named("Python ≥ 3.11, eq. 13, C_opt(0.01, 0.05) ≈ 0.481") and not COUNT.findall("the tests")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_test_counts_and_only_installed_versions(doc):
    text = doc.read_text()
    assert not COUNT.findall(text), f"{doc.name} states test counts, which every release changes"
    for dist, stated in versions_named(text):
        try:
            have = version(dist)
        except PackageNotFoundError:
            continue  # an optional extra that is not installed here
        parts = stated.split(".")
        got = have.split(".")[:len(parts)]
        assert all(a in ("x", b) for a, b in zip(parts, got)), \
            f"{doc.name} says {dist} {stated}, but {have} is installed: say it without the version, or update it"


def test_the_readme_says_how_tests_skip():
    """Skips are named honestly, with where their reasons are printed, not only the browser's."""
    text = (ROOT / "README.md").read_text()
    para = text[text.index("the second runs the test suite"):text.index("---")]
    assert "skipped" in para and "-ra" in para and "chromium" in para and "OpenStreetMap" in para
