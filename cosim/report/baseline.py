"""Comparisons against a reference per group (``cosim report --baseline KEY=VALUE``), and the best of one side
against the best of the other (``--best-by``).

Configurations are described by their scenarios' dotted keys (the store's ``scenario_json``). With
``--baseline comms.fusion=none``:

- **groups**: configurations that agree on every key that varies in the store except ``comms.fusion`` and the
  keys that follow from another (:func:`group_keys`: a rule's own settings, such as ``measurements``'
  ``comms.frame_max_age_s``, follow from ``comms.fusion``; a planner's, such as ``planner.beam``, from
  ``planner.kind``); in each,
  every configuration is compared with the group's baseline (``comms.fusion = "none"``) on the paired trials:
  the Hodges-Lehmann shift (negative: faster than the baseline) with its bootstrap 95 % interval, as a share of
  the baseline's median, and the signed-rank p-value (two-sided), with Holm's correction over every comparison
  of the table (``baseline.csv``; the heat map ``baseline_heatmap.png`` has one column per value of
  ``--across KEY``).
- **best against best** (``--best-by KEY,KEY``): within each context (the values of those keys), the
  configurations with the baseline value form one side ("without": here, no sharing) and the rest the other
  ("with"), leaving out ``--exclude KEY=VALUE`` (e.g. the ``centralized`` reference). The best of the "without"
  side is the one with the lowest median; each "with" candidate is tested against it (one-sided signed-rank
  test that the candidate is faster, Holm over the candidates of the context), and the table reports the
  candidate with the largest shift. Choosing the "without" side's best on the same trials favours it (its
  median is the least of several): the comparison is conservative for the "with" side. ``--reference
  KEY=VALUE`` (repeatable) names one more configuration per context (e.g. the paper's team) that both bests
  are compared with (``best.csv``, ``best_vs_best.png``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.common.errors import UserError
from cosim.report.estimators import compare, holm
from cosim.report.loading import ConfigData

#: keys that never define a group (they name or describe a configuration, or follow from others)
IGNORED_KEYS = ("name", "description")


def flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """``{"comms": {"fusion": "none"}}`` -> ``{"comms.fusion": "none"}`` (lists kept as tuples)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = tuple(v) if isinstance(v, list) else v
    return out


def parse_pair(text: str, option: str) -> tuple[str, Any]:
    """``KEY=VALUE`` (VALUE as TOML, a bare word a string, as ``--set``)."""
    import tomllib

    if "=" not in text:
        raise UserError(f"expected KEY=VALUE, got {text!r}", key=option)
    key, raw = (x.strip() for x in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=1e-12)
    return a == b


@dataclass
class Described:
    """A configuration with its scenario's values."""

    data: ConfigData
    values: dict[str, Any]


def describe(data: list[ConfigData], scenarios: dict[str, str]) -> tuple[list[Described], list[str]]:
    """Each configuration's flattened scenario, and the keys whose values differ between configurations."""
    out = []
    for c in data:
        text = scenarios.get(c.name)
        if not text:
            raise UserError(f"configuration {c.name!r} has no scenario in the store (a store written before "
                            "cosim kept them): --baseline needs it", key="--baseline")
        out.append(Described(c, {k: v for k, v in flatten(json.loads(text)).items() if k not in IGNORED_KEYS}))
    keys = sorted({k for d in out for k in d.values})
    varying = [k for k in keys if len({json.dumps(d.values.get(k), sort_keys=True, default=str) for d in out}) > 1]
    return out, varying


def check_key(key: str, described: list[Described], option: str) -> None:
    """A :class:`UserError` naming ``option`` unless some configuration of the store sets scenario key ``key``."""
    if not any(key in d.values for d in described):
        known = sorted({k for d in described for k in d.values})
        raise UserError(f"no scenario key {key!r} in the store's configurations (keys look like comms.fusion; "
                        f"e.g. {', '.join(known[:6])}, ...)", key=option)


def label(values: dict[str, Any], keys: list[str]) -> str:
    return ", ".join(f"{k.split('.')[-1]}={values.get(k)}" for k in keys) or "all"


def _value(d: Described, k: str) -> str:
    return json.dumps(d.values.get(k), sort_keys=True, default=str)


def _determines(described: list[Described], a: str, b: str) -> bool:
    """Whether key ``b``'s value is a function of key ``a``'s over the store's configurations."""
    seen: dict[str, str] = {}
    return all(seen.setdefault(_value(d, a), _value(d, b)) == _value(d, b) for d in described)


def group_keys(described: list[Described], varying: list[str], key: str) -> list[str]:
    """The keys that define the groups of ``--baseline key=...``: the varying keys but ``key``, those whose
    value follows from ``key``'s (that setting's own options), and those that follow from another kept key
    (kept first: the keys of more distinct values, then those never unset, then by name)."""
    rest = [k for k in varying if k != key and not _determines(described, key, k)]
    order = sorted(rest, key=lambda k: (-len({_value(d, k) for d in described}),
                                        any(d.values.get(k) is None for d in described), k))
    kept: list[str] = []
    for k in order:
        if not any(_determines(described, j, k) for j in kept):
            kept.append(k)
    return [k for k in rest if k in kept]


def baseline_pairs(described: list[Described], varying: list[str], key: str, value: Any, *,
                   unmatched: list | None = None) -> tuple[list[tuple[Described, Described]], list[str]]:
    """Each configuration without ``key = value`` with its group's baseline (module docstring), and the keys that
    define the groups. The names of configurations whose group has no baseline are appended to ``unmatched``."""
    check_key(key, described, "--baseline")
    group_keys_ = group_keys(described, varying, key)
    base = {tuple(_value(d, k) for k in group_keys_): d for d in described if same(d.values.get(key), value)}
    if not base:
        raise UserError(f"no configuration has {key} = {value!r}", key="--baseline")
    pairs = []
    for d in described:
        if same(d.values.get(key), value):
            continue
        b = base.get(tuple(_value(d, k) for k in group_keys_))
        if b is None:
            if unmatched is not None:
                unmatched.append(d.data.name)
            continue
        pairs.append((d, b))
    return pairs, group_keys_


def baseline_rows(described: list[Described], varying: list[str], key: str, value: Any, *,
                  B: int = 2000, unmatched: list | None = None) -> list[dict[str, Any]]:
    """Every configuration against its group's baseline (module docstring); Holm over the table. The names of
    configurations whose group has no baseline are appended to ``unmatched``."""
    pairs, group_keys_ = baseline_pairs(described, varying, key, value, unmatched=unmatched)
    rows = []
    for d, b in pairs:
        r = compare(d.data, b.data, B=B)
        rows.append({"config": d.data.name, "baseline": b.data.name, "group": label(d.values, group_keys_),
                     key: d.values.get(key), **{k: d.values.get(k) for k in group_keys_}, **r})
    if rows:
        adj = holm(np.array([r["p_two_sided"] for r in rows], dtype=float))
        for r, p in zip(rows, adj):
            r["p_holm"] = float(p)
    return rows


def _matches(d: Described, pairs: list[tuple[str, Any]]) -> bool:
    return all(same(d.values.get(k), v) for k, v in pairs)


def best_rows(described: list[Described], key: str, value: Any, by: list[str], *,
              exclude: list[tuple[str, Any]] = (), reference: list[tuple[str, Any]] = (),
              B: int = 2000) -> list[dict[str, Any]]:
    """Per context (the values of ``by``): the best "with" candidate against the best "without" configuration,
    and both against ``reference`` (module docstring)."""
    for k in by:
        check_key(k, described, "--best-by")
    contexts: dict[tuple, list[Described]] = {}
    for d in described:
        contexts.setdefault(tuple(json.dumps(d.values.get(k), default=str) for k in by), []).append(d)
    rows = []
    for ctx, members in contexts.items():
        cands = [d for d in members if not any(_matches(d, [p]) for p in exclude)]
        without = [d for d in cands if same(d.values.get(key), value)]
        with_ = [d for d in cands if not same(d.values.get(key), value)]
        if not without or not with_:
            continue
        med = lambda d: float(np.median(d.data.times)) if d.data.times.size else math.inf  # noqa: E731
        best_wo = min(without, key=med)
        tests = [compare(d.data, best_wo.data, B=B) for d in with_]
        p_holm = holm(np.array([t["p_a_faster"] for t in tests], dtype=float))
        k = int(np.nanargmin([t["hl_shift_s"] for t in tests]))
        row = {"context": label(members[0].values, by), **{b: members[0].values.get(b) for b in by},
               "best_without": best_wo.data.name, "best_with": with_[k].data.name, "candidates": len(with_),
               **{f"with_vs_without_{n}": v for n, v in tests[k].items() if n not in ("a", "b")},
               "with_vs_without_p_holm": float(p_holm[k])}
        ref = [d for d in members if reference and _matches(d, list(reference))] if reference else []
        if ref:
            r0 = ref[0]
            row["reference"] = r0.data.name
            for side, d in (("with", with_[k]), ("without", best_wo)):
                c = compare(d.data, r0.data, B=B)
                row.update({f"{side}_vs_reference_{n}": v for n, v in c.items() if n not in ("a", "b")})
        rows.append(row)
    return rows
