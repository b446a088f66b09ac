"""Settings that components own: a planner's or a fusion rule's typed settings, read from its scenario section.

A component (a :class:`~cosim.planning.base.Planner`, a :class:`~cosim.belief.rules.FusionRule`) declares its
settings as a dataclass ``Settings`` on the class: each field is a key of its section (``[planner]`` for
planners, ``[comms]`` for fusion rules) with its type and default, and an optional method ``problems()``
yields ``(field, message)`` for values out of range. The scenario loader (:mod:`cosim.config.scenario`)
type-checks the keys, builds the chosen component's settings once and hands them to the component through
its context; the component never reads the scenario. A component without settings declares none.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

from cosim.common.errors import UserError

_NAMED = {"int": int, "float": float, "bool": bool, "str": str, "list": list, "float | None": float | None,
          "str | None": str | None, "list | None": list | None, "int | None": int | None}


def check_type(value: Any, tp: Any, key: str, file: str | None) -> Any:
    """``value`` coerced to the annotation ``tp`` (a type or its name): an int for a float, or a
    :class:`UserError` naming ``key`` and ``file``."""
    tp = _NAMED.get(tp, tp) if isinstance(tp, str) else tp
    allowed = typing.get_args(tp) if isinstance(tp, types.UnionType) else (tp,)
    if value is None:
        if type(None) in allowed:
            return None
        raise UserError("must be set (null is not allowed)", file=file, key=key)
    for t in allowed:
        if t is type(None):
            continue
        if t is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            v = float(value)
            if not math.isfinite(v):
                raise UserError(f"must be a finite number, got {value!r}", file=file, key=key)
            return v
        if t is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if t in (bool, str, list) and isinstance(value, t):
            return value
    names = " or ".join("null" if t is type(None) else t.__name__ for t in allowed)
    raise UserError(f"must be {names}, got {type(value).__name__} {value!r}", file=file, key=key)


def settings_class(component: Any) -> type | None:
    """The ``Settings`` dataclass a component class declares, or None."""
    cls = getattr(component, "Settings", None)
    return cls if isinstance(cls, type) and dataclasses.is_dataclass(cls) else None


def setting_names(component: Any) -> tuple[str, ...]:
    """The keys a component's settings declare."""
    cls = settings_class(component)
    return tuple(f.name for f in dataclasses.fields(cls)) if cls is not None else ()


def make_settings(component: Any, values: dict[str, Any], *, section: str, file: str | None = None) -> Any:
    """The component's settings from the keys given (``values``; the others keep their defaults), type-checked
    and range-checked (its ``problems()``); None for a component without settings. Every problem is a
    :class:`UserError` naming ``file`` and ``section.key``."""
    cls = settings_class(component)
    if cls is None:
        return None
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {k: check_type(v, fields[k].type, f"{section}.{k}", file) for k, v in values.items() if k in fields}
    out = cls(**kwargs)
    for name, msg in getattr(out, "problems", lambda: ())():
        raise UserError(msg, file=file, key=f"{section}.{name}")
    return out


def settings_dict(settings: Any) -> dict[str, Any]:
    """A settings object as a plain mapping (empty for None)."""
    return {} if settings is None else dataclasses.asdict(settings)
