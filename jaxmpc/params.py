"""Validated parameter pytrees, loaded from TOML.

Every plant's parameters are a frozen dataclass registered as a pytree
(`jax.tree_util.register_dataclass`): float fields are leaves, so they can be
vmapped over and differentiated; the integer fields that fix shapes or loop
counts (substeps, Newton iterations) are static metadata.

Loading is strict and happens before anything is traced. A file with a
missing, unknown, non-finite or out-of-range field raises a `ValueError` that
names the field (as `section.key`) and the allowed range.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Spec:
    """What one TOML field may hold.

    Attributes:
      key: dotted TOML path, e.g. ``"link.mass"``.
      attr: the dataclass attribute it fills.
      lo, hi: allowed closed range (None = unbounded); `lo_open` makes lo exclusive.
      shape: expected array shape, () for a scalar.
      integer: the value must be an integer.
      default: used when the key is absent (None = required).
      unit: shown in error messages.
    """

    key: str
    attr: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    shape: tuple[int, ...] = ()
    integer: bool = False
    default: Any = None
    unit: str = ""

    def allowed(self) -> str:
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        kind = "an integer" if self.integer else "a finite number"
        shape = "" if not self.shape else f" array of shape {self.shape} of"
        bracket = "(" if self.lo_open else "["
        unit = f" {self.unit}" if self.unit else ""
        return f"{shape} {kind} in {bracket}{lo}, {hi}]{unit}".strip()


def _lookup(tree: dict, key: str):
    node = tree
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def _leaf_keys(tree: dict, prefix: str = "") -> list[str]:
    keys = []
    for k, v in tree.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            keys += _leaf_keys(v, path + ".")
        else:
            keys.append(path)
    return keys


def _is_numeric(value: Any) -> bool:
    """Real numbers, or (nested) lists / arrays of them; not bools or strings."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    if isinstance(value, (list, tuple)):
        return all(_is_numeric(v) for v in value)
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_))


def check_value(spec: Spec, value: Any, where: str = "") -> np.ndarray:
    """Validates one value against its spec; returns it as a float64 numpy array.

    Raises:
      ValueError: naming `where + spec.key` and the allowed range.
    """
    name = f"{where}{spec.key}"
    if not _is_numeric(value):
        raise ValueError(f"{name}: got {value!r}; expected {spec.allowed()}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: got {value!r}; expected {spec.allowed()}") from None
    if arr.shape != spec.shape:
        raise ValueError(f"{name}: got shape {arr.shape}; expected {spec.allowed()}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: got non-finite {value!r}; expected {spec.allowed()}")
    if spec.integer and not np.all(arr == np.round(arr)):
        raise ValueError(f"{name}: got {value!r}; expected {spec.allowed()}")
    bad_lo = spec.lo is not None and (
        np.any(arr <= spec.lo) if spec.lo_open else np.any(arr < spec.lo)
    )
    bad_hi = spec.hi is not None and np.any(arr > spec.hi)
    if bad_lo or bad_hi:
        raise ValueError(f"{name}: got {value!r}; expected {spec.allowed()}")
    return arr


def parse(
    tree: dict,
    specs: Sequence[Spec],
    source: str,
    ignore_sections: Sequence[str] = (),
) -> dict[str, np.ndarray]:
    """Validates a parsed TOML tree against `specs`.

    Args:
      tree: the dict from `tomllib`.
      specs: every allowed field.
      source: file name, for messages.
      ignore_sections: top-level tables that another parser owns.

    Returns:
      {attr: float64 array} for every spec (defaults filled in).
    """
    known = {s.key for s in specs}
    for key in _leaf_keys(tree):
        if key.split(".")[0] in ignore_sections:
            continue
        if key not in known:
            raise ValueError(
                f"{source}: unknown field '{key}'; allowed fields are: {', '.join(sorted(known))}"
            )
    out = {}
    for spec in specs:
        try:
            value = _lookup(tree, spec.key)
        except KeyError:
            if spec.default is None:
                raise ValueError(
                    f"{source}: missing field '{spec.key}'; expected {spec.allowed()}"
                ) from None
            value = spec.default
        out[spec.attr] = check_value(spec, value, where=f"{source}: ")
    return out


def read_toml(path: str | Path) -> tuple[dict, str]:
    """Reads a TOML file; a syntax error becomes a ValueError naming the file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f), path.name
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name}: not valid TOML: {e}") from None


def packaged_toml(name: str) -> tuple[dict, str]:
    """Reads one of the parameter files shipped in `jaxmpc/data/`."""
    return read_toml(Path(__file__).parent / "data" / name)


def pytree_dataclass(static: Sequence[str] = ()) -> Callable[[type], type]:
    """Freezes a dataclass and registers it as a pytree.

    Fields named in `static` become pytree metadata (shapes and loop counts);
    every other field is a leaf.
    """

    def wrap(cls):
        cls = dataclass(frozen=True)(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        return jax.tree_util.register_dataclass(
            cls,
            data_fields=[n for n in names if n not in static],
            meta_fields=[n for n in names if n in static],
        )

    return wrap


def build(cls: type, values: dict[str, np.ndarray], static: Sequence[str] = ()) -> Any:
    """Makes `cls` from validated values: leaves become jnp arrays of the
    default float dtype (float32, or float64 under `jax_enable_x64`); static
    fields become Python ints."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        v = values[f.name]
        kwargs[f.name] = int(v) if f.name in static else jnp.asarray(v, dtype=jnp.result_type(float))
    return cls(**kwargs)


def replace(params: Any, **changes: Any) -> Any:
    """`dataclasses.replace` for parameter pytrees (works on traced values)."""
    return dataclasses.replace(params, **changes)


def is_concrete(x: Any) -> bool:
    """True when `x` holds values that can be checked now (not a tracer)."""
    return not isinstance(x, jax.core.Tracer)


def finite_positive(name: str, x: Any, allow_zero: bool = False) -> None:
    """Raises ValueError when a concrete scalar or array is not finite and positive."""
    if not is_concrete(x):
        return
    arr = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(arr) | ((arr < 0) if allow_zero else (arr <= 0))
    if np.any(bad):
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise ValueError(f"{name}: got {x!r}; expected finite values in {rng}")


__all__ = [
    "Spec",
    "build",
    "check_value",
    "finite_positive",
    "is_concrete",
    "packaged_toml",
    "parse",
    "pytree_dataclass",
    "read_toml",
    "replace",
]

