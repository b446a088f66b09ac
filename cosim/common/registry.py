"""Named implementations of a component kind (planners, fusion rules), and ``"module:attr"`` lookups.

A scenario names an implementation either by a registered name (``planner.kind = "mi"``) or as
``"module:attr"`` (``planner.kind = "my_planners:GreedyMass"``): the module is imported from the
scenario's folder first, then from the current folder, then from ``sys.path`` (the ``cosim`` command's
``sys.path`` holds its own folder, not the one it runs in, so ``cosim run --set planner.kind=mine:Planner``
from the folder of ``mine.py`` would not find it otherwise). Every failure is a
:class:`~cosim.common.errors.UserError` that names the key and the known names; a module that cannot be
imported is a :class:`PluginImportError` (a sweep's worker that meets one stops the sweep).

Worker processes must import the same modules: a spawned sweep worker, or a Dask worker that unpickles a
scenario whose planner settings are an instance of the plug-in's own ``Settings`` class.
:func:`plugin_sources` says where a loaded plug-in's top-level module came from when cosim found it in one of
its own folders (the scenario's folder or the current folder), so that the executors can hand it on
(:mod:`cosim.study.executors`).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from cosim.common.errors import UserError

T = TypeVar("T")


class PluginImportError(UserError):
    """The module of a ``"module:attr"`` plug-in cannot be imported (not found, or it raised while importing).

    ``module`` is the module named by the spec, ``spec`` the spec, ``reason`` the import's own error
    (``ModuleNotFoundError: No module named 'x'``), ``looked_in`` the folders searched besides ``sys.path``.
    """

    def __init__(self, message: str, *, module: str, spec: str, reason: str, looked_in: tuple[str, ...] = (),
                 file: str | None = None, key: str | None = None):
        self.module = module
        self.spec = spec
        self.reason = reason
        self.looked_in = tuple(looked_in)
        super().__init__(message, file=file, key=key)

    def __reduce__(self):  # picklable (a worker process may send it back)
        return _plugin_import_error, (self.message, self.module, self.spec, self.reason, self.looked_in,
                                      self.file, self.key)


def _plugin_import_error(message, module, spec, reason, looked_in, file, key) -> PluginImportError:
    return PluginImportError(message, module=module, spec=spec, reason=reason, looked_in=looked_in, file=file,
                             key=key)


class Registry(Generic[T]):
    """Implementations of one component kind, by name.

    Parameters
    ----------
    kind : what the entries are, for messages ("planner", "fusion rule").
    key : the scenario key that names one ("planner.kind").
    check : called with a resolved object; raises ``TypeError`` with a reason if it is not usable.
    """

    def __init__(self, kind: str, key: str, check: Callable[[Any], None] | None = None):
        self.kind = kind
        self.key = key
        self._check = check
        self._items: dict[str, T] = {}
        self._aliases: dict[str, str] = {}

    def register(self, name: str, obj: T | None = None, *, aliases: tuple[str, ...] = ()):
        """Register ``obj`` under ``name`` (usable as a decorator: ``@REGISTRY.register("mine")``)."""
        def add(o: T) -> T:
            if ":" in name or not name:
                raise ValueError(f"a registered {self.kind} name may not be empty or contain ':': {name!r}")
            if self._check is not None:
                self._check(o)
            self._items[name] = o
            for a in aliases:
                self._aliases[a] = name
            return o

        return add(obj) if obj is not None else add

    def unregister(self, name: str) -> T:
        """Remove ``name`` (and its aliases); returns what it named. KeyError if it is not registered."""
        obj = self._items.pop(name)
        self._aliases = {a: n for a, n in self._aliases.items() if n != name}
        return obj

    def names(self) -> list[str]:
        """Registered names (aliases not included), in registration order."""
        return list(self._items)

    def canonical(self, name: str) -> str:
        """The registered name behind an alias (or ``name`` itself)."""
        return self._aliases.get(name, name)

    def resolve(self, spec: str, *, base_dir: str | None = None, file: str | None = None) -> T:
        """The implementation ``spec`` names: a registered name, an alias, or ``"module:attr"``."""
        if not isinstance(spec, str) or not spec:
            raise UserError(f"must name a {self.kind}: one of {', '.join(self.names())} or 'module:attr'",
                            file=file, key=self.key)
        if ":" not in spec:
            name = self.canonical(spec)
            if name not in self._items:
                known = ", ".join(self.names() + sorted(self._aliases))
                raise UserError(f"unknown {self.kind} {spec!r}; known: {known}, or 'module:attr' for your own",
                                file=file, key=self.key)
            return self._items[name]
        obj = load_attr(spec, base_dir=base_dir, file=file, key=self.key, what=self.kind)
        if self._check is not None:
            try:
                self._check(obj)
            except TypeError as exc:
                raise UserError(f"{spec!r} is not a {self.kind}: {exc}", file=file, key=self.key) from None
        return obj


def load_attr(spec: str, *, base_dir: str | None = None, file: str | None = None, key: str | None = None,
              what: str = "object") -> Any:
    """Import ``"package.module:attr.sub"``, looking in ``base_dir`` first, then in the current folder, then in
    ``sys.path``."""
    mod_name, _, attr = spec.partition(":")
    if not mod_name or not attr:
        raise UserError(f"{spec!r} must be 'module:attr'", file=file, key=key)
    folders = list(dict.fromkeys(str(Path(d)) for d in (base_dir, os.getcwd()) if d))
    sys.path[:0] = folders  # in front, in this order, even where sys.path has them further down
    try:
        module = importlib.import_module(mod_name)
    except Exception as exc:  # noqa: BLE001 - not found, or the user's module failed while importing
        where = ", ".join(folders + ["sys.path"])
        reason = f"{type(exc).__name__}: {exc}"
        raise PluginImportError(f"cannot import module {mod_name!r} for the {what} {spec!r} (looked in {where}): "
                                f"{reason}", module=mod_name, spec=spec, reason=reason, looked_in=tuple(folders),
                                file=file, key=key) from None
    finally:
        for d in folders:
            sys.path.remove(d)  # the first one: ours
    obj: Any = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise UserError(f"module {mod_name!r} has no attribute {attr!r} (the {what} {spec!r})",
                            file=file, key=key)
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class PluginSource:
    """Where the top-level module of a loaded plug-in lives, when cosim found it in one of its own folders.

    ``module``: the top-level module or package (the first part of the spec's dotted module name); ``path``: its
    file (``name.py``) or its package folder; ``folder``: the folder holding it (the scenario's or the current
    folder, where :func:`load_attr` found it).
    """

    module: str
    path: str
    folder: str

    @property
    def is_package(self) -> bool:
        return Path(self.path).is_dir()


def plugin_sources(specs: Iterable[str], *, base_dir: str | None = None) -> list[PluginSource]:
    """For each ``"module:attr"`` among ``specs`` (registered names are skipped), where its top-level module
    came from, if :func:`load_attr` found it in ``base_dir`` or the current folder; modules found on ``sys.path``
    (installed, or on ``PYTHONPATH``) are not listed: a worker finds them the way this process did, when its
    environment is the same. The modules are imported here if they are not yet (a :class:`PluginImportError`
    if they cannot be)."""
    ours = {Path(d).resolve() for d in (base_dir, os.getcwd()) if d}
    out: dict[str, PluginSource] = {}
    for spec in specs:
        if not isinstance(spec, str) or ":" not in spec:
            continue
        top = spec.partition(":")[0].split(".")[0]
        if top not in sys.modules:
            load_attr(spec, base_dir=base_dir)
        f = getattr(sys.modules.get(top), "__file__", None)
        if not f:  # a namespace package or a built-in module: nothing to hand on
            continue
        p = Path(f).resolve()
        path = p.parent if p.name == "__init__.py" else p
        if path.parent in ours:
            out.setdefault(top, PluginSource(top, str(path), str(path.parent)))
    return list(out.values())
