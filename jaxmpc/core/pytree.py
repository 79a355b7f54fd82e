"""Pytree helpers shared by plants, control and analysis (no I/O)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np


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


def from_values(cls: type, values: Mapping[str, Any], static: Sequence[str] = ()) -> Any:
    """Makes `cls` from validated values: leaves become jnp arrays of the default
    float dtype (float32, or float64 under `jax_enable_x64`); static fields ints."""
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


def all_finite(tree: Any) -> jax.Array:
    """() bool: every leaf of `tree` is finite."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def cast(tree: Any, dtype) -> Any:
    """Every floating leaf of `tree` as `dtype` (ints, bools and keys untouched)."""
    def one(x):
        if isinstance(x, (jax.Array, np.ndarray)) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype)
        return x

    return jax.tree_util.tree_map(one, tree)


def stack(trees: Sequence[Any]) -> Any:
    """Stacks equal-structure pytrees along a new leading axis."""
    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *trees)


def concatenate(*batches: Any) -> Any:
    """Concatenates batched pytrees along their leading axis."""
    return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *batches)


def take(tree: Any, index) -> Any:
    """Row `index` of every leaf of a batched pytree."""
    return jax.tree_util.tree_map(lambda x: x[index], tree)


__all__ = ["all_finite", "cast", "concatenate", "finite_positive", "from_values", "is_concrete",
           "pytree_dataclass", "replace", "stack", "take"]
