"""Reading and writing TOML: one reader (syntax errors name the file), one small writer."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np


def read_toml(path: str | Path) -> tuple[dict, str]:
    """(parsed tree, file text) of a TOML file.

    Raises:
      ValueError: "<file>: not valid TOML: ..." for a syntax error.
      FileNotFoundError: when the file does not exist.
    """
    path = Path(path)
    text = path.read_text()
    return parse_toml(text, path.name), text


def parse_toml(text: str, source: str) -> dict:
    """The tree of TOML `text`; a syntax error becomes a ValueError naming `source`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{source}: not valid TOML: {e}") from None


def packaged_path(name: str) -> Path:
    """A file shipped in `jaxmpc/data/`."""
    return Path(__file__).resolve().parents[1] / "data" / name


def _value(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dump_toml(tables: dict[str, dict], header: str = "") -> str:
    """TOML text of flat tables of scalars, strings and arrays (None values are left out)."""
    lines = [f"# {line}" for line in header.splitlines()]
    for name, table in tables.items():
        if lines:
            lines.append("")
        lines.append(f"[{name}]")
        lines += [f"{k} = {_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


__all__ = ["dump_toml", "packaged_path", "parse_toml", "read_toml"]
