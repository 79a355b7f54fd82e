"""The cable robot's plant step on lanes: the batch-last layout its fused kernels share.

A fused kernel (`cable_pallas` on a GPU, `cable_ckernel` on a CPU) runs the very
functions of `cable_kernels` with each scalar of that code standing for a row of
variants. This module lays a batch out for them: every parameter leaf and state
field becomes rows of a (rows, lanes) array, one lane per variant (`pack`), and
inside a kernel `unpack` gives `cable_kernels` its parameters and state back as
rows (`_Lanes`, `_SameOnEveryAxis`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.plants import cable_kernels

STATE_FIELDS = (3, 4, 3, 3)
"""Scalars of (position, quat, velocity, omega)."""
_BOUNDS = tuple(int(b) for b in np.cumsum((0,) + STATE_FIELDS))
SLICES = tuple(zip(_BOUNDS[:-1], _BOUNDS[1:]))
"""Each state field's rows [start, stop) in a kernel's input and output."""
N_STATE = _BOUNDS[-1]
N_INPUT = N_STATE + cable_kernels.N
"""Input rows: the state, then the six torques."""


class _SameOnEveryAxis:
    """A per-axis parameter given as one scalar per variant, inside a kernel: every
    axis index reads the same row (`cable_kernels._axis` would otherwise index the
    lanes of the row)."""

    shape, ndim = (cable_kernels.N,), 1

    def __init__(self, row):
        self.row = row

    def __getitem__(self, index):
        return self.row


class _Lanes:
    """A per-variant array parameter inside a kernel: indexing it down to one
    element loads that element's row of lanes."""

    def __init__(self, ref, offset: int, shape: tuple):
        self.ref, self.offset, self.shape = ref, offset, shape
        self.ndim = len(shape)

    def __getitem__(self, index):
        index = index if isinstance(index, tuple) else (index,)
        strides = np.cumprod((1,) + self.shape[::-1])[::-1][1:]
        offset = self.offset + int(sum(int(i) * int(st) for i, st in zip(index, strides)))
        rest = self.shape[len(index):]
        return self.ref[offset, :] if not rest else _Lanes(self.ref, offset, rest)


class Layout(NamedTuple):
    """Where each parameter leaf sits in the parameter rows (static)."""

    tree: object  # the parameters' pytree structure
    shapes: tuple  # each leaf's shape per variant
    offsets: tuple  # each leaf's first row (and the total, last)
    per_axis: tuple  # whether each leaf is one of cable_kernels.PER_AXIS_FIELDS

    @property
    def rows(self) -> int:
        return int(self.offsets[-1])


def _columns(x, batched: bool, n: int) -> jax.Array:
    """Leaf x as (n, k) columns: one row per variant, broadcast when unbatched."""
    shape = x.shape[1:] if batched else x.shape
    return jnp.broadcast_to(x if batched else x[None], (n,) + shape).reshape(n, -1)


def _batch_last(columns: list, rows: int, lanes: int, dtype) -> jax.Array:
    """(rows, lanes) array: the columns side by side, transposed, padded with zero rows
    and with copies of the last variant (so padding lanes compute a real plant)."""
    m = jnp.concatenate([c.astype(dtype) for c in columns], axis=1).T
    m = jnp.pad(m, ((0, 0), (0, lanes - m.shape[1])), mode="edge")
    return jnp.pad(m, ((0, rows - m.shape[0]), (0, 0)))


def pack(p, state: tuple, batched, lane_multiple: int, row_multiple=None):
    """Lays out a batch: (layout, params (rows, lanes), inputs (rows, lanes), n).

    Args:
      p: CableRobotParams whose leaves have a leading batch axis where `batched`
        says so; state: (position, quat, velocity, omega, torque), each (n, k) or
        unbatched (k,).
      batched: (p's tree of bools, then one bool per state argument); None: all.
      lane_multiple: lanes are n rounded up to a multiple of this.
      row_multiple: rows -> rows rounded by this function (None: exact).
    """
    p_paths, p_tree = jax.tree_util.tree_flatten_with_path(p)
    p_leaves = [x for _, x in p_paths]
    per_axis = tuple(jax.tree_util.keystr(k).lstrip(".") in cable_kernels.PER_AXIS_FIELDS
                     for k, _ in p_paths)
    if batched is None:
        p_batched, s_batched = [True] * len(p_leaves), [True] * len(state)
    else:
        p_batched, s_batched = jax.tree_util.tree_leaves(batched[0]), list(batched[1:])
    n = next(x.shape[0] for x, b in zip(list(p_leaves) + list(state), p_batched + s_batched)
             if b)
    dtype = jnp.result_type(state[0])
    lanes = -(-n // lane_multiple) * lane_multiple
    shapes = tuple(x.shape[1:] if b else x.shape for x, b in zip(p_leaves, p_batched))
    offsets = tuple(int(o) for o in np.cumsum([0] + [int(np.prod(s)) for s in shapes]))
    layout = Layout(p_tree, shapes, offsets, per_axis)
    rounded = row_multiple or (lambda r: r)
    params = _batch_last([_columns(x, b, n) for x, b in zip(p_leaves, p_batched)],
                         rounded(layout.rows), lanes, dtype)
    inputs = _batch_last([_columns(x, b, n) for x, b in zip(state, s_batched)],
                         rounded(N_INPUT), lanes, dtype)
    return layout, params, inputs, n


def unpack(layout: Layout, params_ref, inputs_ref):
    """Inside a kernel: (parameters as `cable_kernels` reads them, state as tuples of
    rows, torques as a tuple of rows) from the refs (or arrays) `pack` laid out."""

    def view(offset, shape, axis):
        if shape:
            return _Lanes(params_ref, int(offset), tuple(shape))
        row = params_ref[int(offset), :]
        return _SameOnEveryAxis(row) if axis else row

    views = [view(o, s, a) for o, s, a in zip(layout.offsets, layout.shapes, layout.per_axis)]
    pk = jax.tree_util.tree_unflatten(layout.tree, views)
    rows = [inputs_ref[k, :] for k in range(N_INPUT)]
    s = tuple(tuple(rows[a:b]) for a, b in SLICES)
    return pk, s, tuple(rows[N_STATE:N_INPUT])


def fields(out: jax.Array, n: int) -> tuple:
    """(position, quat, velocity, omega), each (n, k), from a kernel's (rows, lanes) output."""
    out = out[:N_STATE, :n].T
    return tuple(out[:, a:b] for a, b in SLICES)


def fused(xla, lanes):
    """A step that is `xla` on one variant and for derivatives, and `lanes` under vmap.

    xla(p, position, quat, velocity, omega, torque) -> outputs (a pytree of arrays);
    lanes(same arguments, batched=(p's tree of bools, one bool per state argument))
    -> the same outputs with a leading batch axis: the kernel. Derivatives go
    through `xla` (`custom_jvp`), so tuning through a fused step works unchanged.
    """

    @jax.custom_batching.custom_vmap
    def batched(*args):
        return xla(*args)

    @batched.def_vmap
    def _rule(axis_size, in_batched, *args):
        out = lanes(*args, batched=tuple(in_batched))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    @jax.custom_jvp
    def step(*args):
        return batched(*args)

    @step.defjvp
    def _jvp(primals, tangents):
        return jax.jvp(xla, primals, tangents)

    return step


__all__ = ["Layout", "N_INPUT", "N_STATE", "SLICES", "STATE_FIELDS", "fields", "fused", "pack",
           "unpack"]
