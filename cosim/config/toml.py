"""TOML as cosim reads it: files with one-line errors, and ``--set KEY=VALUE`` overrides.

One reader for scenario, sweep, base and recipe files, so the error handling is written once.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from cosim.common.errors import UserError


def parse_override(text: str) -> tuple[str, Any]:
    """``"agents.count=4"`` -> ``("agents.count", 4)``; the value is TOML, else a bare string."""
    if "=" not in text:
        raise UserError(f"--set expects KEY=VALUE, got {text!r}", key=text)
    key, raw = text.split("=", 1)
    key = key.strip()
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def read_toml(path: str | Path, *, what: str = "file", key: str | None = None) -> tuple[dict[str, Any], bytes]:
    """Read a TOML file: ``(data, raw bytes)``; every problem is a one-line :class:`UserError`.

    ``what`` names the kind of file in the message ("scenario file", "sweep file", ...).
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{what} does not exist" if not p.exists() else f"{what} is not a file", file=str(p), key=key)
    try:
        raw = p.read_bytes()
        return tomllib.loads(raw.decode("utf-8")), raw
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"not valid TOML ({exc})", file=str(p), key=key) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read ({exc})", file=str(p), key=key) from None
