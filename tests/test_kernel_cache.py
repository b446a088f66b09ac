"""cosim's cached kernels are keyed on every kernel source, not only their own file (cosim.common.kernel_cache):
an edit to one module's kernels must not leave another module's cached kernel running the old code inlined."""

from __future__ import annotations

import ast
from pathlib import Path

from cosim.common.kernel_cache import PACKAGE_DIR, kernel_digest


def _cached_kernel_lines(tree: ast.Module) -> list[int]:
    """Lines of the decorators ``...(cache=True)`` in a module."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            for d in node.decorator_list:
                if isinstance(d, ast.Call) and any(k.arg == "cache" and isinstance(k.value, ast.Constant)
                                                   and k.value.value is True for k in d.keywords):
                    out.append(d.lineno)
    return out


def test_every_module_with_cached_kernels_imports_the_keyed_cache_before_them():
    seen = 0
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        tree = ast.parse(path.read_text())
        lines = _cached_kernel_lines(tree)
        if not lines:
            continue
        seen += 1
        imp = [n.lineno for n in tree.body if isinstance(n, ast.Import)
               and any(a.name == "cosim.common.kernel_cache" for a in n.names)]
        assert imp and imp[0] < min(lines), f"{path.relative_to(PACKAGE_DIR)}: import cosim.common.kernel_cache " \
                                            f"before its first cached kernel (line {min(lines)})"
    assert seen >= 10  # the filters, fusion, worker, planners, camera, radio, UAVs, network, buildings


def test_the_digest_follows_the_kernel_sources_and_nothing_else(tmp_path: Path):
    (tmp_path / "sub").mkdir()
    kern = tmp_path / "sub" / "kern.py"
    kern.write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1\n")
    plain = tmp_path / "plain.py"
    plain.write_text("X = 1\n")
    d0 = kernel_digest(tmp_path)
    plain.write_text("X = 2\n")  # no numba in it: not a kernel source
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "junk.py").write_text("import numba\n")
    assert kernel_digest(tmp_path) == d0
    kern.write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x + 2\n")
    d1 = kernel_digest(tmp_path)
    assert d1 != d0
    kern.rename(tmp_path / "kern2.py")  # the same bytes elsewhere: another source
    assert kernel_digest(tmp_path) not in (d0, d1)


def test_a_cosim_kernel_is_keyed_on_the_digest_of_every_kernel_source():
    from cosim.belief import worker

    locator = worker._row._cache._impl.locator  # the worker's row runs the filters' kernels, inlined
    stamp = locator.get_source_stamp()
    assert type(locator).__module__ == "cosim.common.kernel_cache"
    assert stamp[1] == kernel_digest() and len(stamp[1]) == 32
