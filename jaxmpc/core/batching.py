"""How a batch of closed loops runs: sharded over the devices, and on a CPU in slices.

Why slices: under `vmap` every operation of the robot's control period is one loop
over the whole batch, and a period is about 2,500 such small fusions. At a few
hundred variants their operands stay in a core's caches; beyond, every fusion goes
to L3 or memory. Measured on this project's 2-core CPU (robot position MPC, float32,
one pinned core, 300 periods): 6.4 us per variant-step for one vmap over 1,024
variants, 3.9 us for the same 1,024 run as 4 sequential slices of 256 (`lax.map`
with a batch size; docs/issue13.md). A GPU wants the opposite (the widest batch),
so there the default is one vmap.

Results equal those of one vmap to round-off, not bit for bit: XLA vectorises a
shorter batch differently (as it does for a different device count).

Width, first match wins:
  1. `width` passed in (None: one vmap);
  2. $JAXMPC_VMAP_WIDTH ("off" or 0: one vmap; else an integer in [1, MAX_WIDTH]);
  3. `DEFAULT_CPU_WIDTH` on a CPU, one vmap elsewhere.
"""

from __future__ import annotations

import math
import os
from typing import Callable

import jax
import jax.numpy as jnp

DEFAULT_CPU_WIDTH = 256
"""Variants a slice on a CPU. One core: 256-384 ran fastest of 128 to 1,024 (3.6-4.0 us per
variant-step, 4.95 at 512); both cores: 128 and 256 tie within the noise (docs/issue13.md)."""
MAX_WIDTH = 1 << 24


def environment_width() -> tuple[bool, int | None]:
    """(whether $JAXMPC_VMAP_WIDTH is set, its width: None for "off" or 0).

    Raises:
      ValueError: it is set to neither "off" nor an integer in [0, MAX_WIDTH].
    """
    env = os.environ.get("JAXMPC_VMAP_WIDTH", "").strip()
    if not env:
        return False, None
    if env.lower() == "off":
        return True, None
    try:
        n = int(env)
    except ValueError:
        n = -1
    if not 0 <= n <= MAX_WIDTH:
        raise ValueError(f"JAXMPC_VMAP_WIDTH: got {env!r}; expected 'off' or an integer "
                         f"in [0, {MAX_WIDTH}] (0: one vmap over the whole batch)")
    return True, n or None


def default_width(platform: str | None = None) -> int | None:
    """The slice width from $JAXMPC_VMAP_WIDTH, else `DEFAULT_CPU_WIDTH` on a CPU and
    None (one vmap) on any other platform (default: JAX's default backend)."""
    given, width = environment_width()
    if given:
        return width
    platform = platform or jax.default_backend()
    return DEFAULT_CPU_WIDTH if platform == "cpu" else None


def vmap_in_slices(f: Callable, width: int | None) -> Callable:
    """`vmap(f)` over the leading axis of every argument, run as sequential slices of at
    most `width` rows (None: one vmap). The slices are equal: the batch is padded with
    copies of its last row to a multiple of their count, and the padding is dropped
    (so one compiled body, and at most count - 1 wasted rows)."""
    if width is not None and width < 1:
        raise ValueError(f"vmap_in_slices: width = {width}; expected None or an integer >= 1")

    def batched(*args):
        n = jax.tree_util.tree_leaves(args)[0].shape[0]
        if width is None or n <= width:
            return jax.vmap(f)(*args)
        count = math.ceil(n / width)
        rows = math.ceil(n / count)
        pad = count * rows - n
        sliced = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)])
            .reshape((count, rows) + x.shape[1:]), args)
        out = jax.lax.map(lambda a: jax.vmap(f)(*a), sliced)
        return jax.tree_util.tree_map(lambda y: y.reshape((count * rows,) + y.shape[2:])[:n],
                                      out)

    return batched


def per_device(f: Callable, sharding: jax.sharding.NamedSharding | None) -> Callable:
    """f (batched over the leading axis) run on each device's rows of `sharding`'s 1-D
    mesh (`shard_map`), every argument and result split along its leading axis; f as
    it is without a sharding or on one device."""
    if sharding is None or sharding.mesh.size == 1:
        return f
    spec = jax.sharding.PartitionSpec(sharding.mesh.axis_names[0])
    # check_vma off: the rollout's scans start from constants (replicated) and carry
    # per-variant values; every row is independent, so no collective is ever needed.
    return jax.shard_map(f, mesh=sharding.mesh, in_specs=spec, out_specs=spec, check_vma=False)


def batched_program(f: Callable, sharding=None, width: int | None | str = "default") -> Callable:
    """jit of f vmapped over the leading axis, split over `sharding`'s devices and, within
    each, run in slices of `width` rows ("default": `default_width()`; None: one vmap)."""
    width = default_width() if width == "default" else width
    return jax.jit(per_device(vmap_in_slices(f, width), sharding))


__all__ = ["DEFAULT_CPU_WIDTH", "MAX_WIDTH", "batched_program", "default_width",
           "environment_width", "per_device", "vmap_in_slices"]
