"""The cable robot's plant step as one fused GPU kernel (Pallas), for batches.

Why: under `vmap`, XLA:GPU compiles one plant evaluation of `cable_kernels` into
many fusions, and their intermediates go through the card's memory: XLA counts
1.1e4 bytes per variant-step, and an H100 ran the step at 82 % of its bandwidth
(docs/issue13.md). In one kernel every intermediate stays in registers; memory
sees the inputs and outputs only (about 0.5 kB per variant-step).

The kernel runs the very functions of `cable_kernels` (`advance`, with the
substeps and RK4 stages in loops: one evaluation in the code, as Triton compiled
eight written-out ones for minutes) on lanes: inside it each scalar of that code
is a (BLOCK,) vector of variants, loaded from one row of a batch-last array. So
the arithmetic is the plant's own; the tests check it against the XLA step in
float64.

Use: `step` has the plant contract's signature. Called on one variant it is the
XLA step; under `vmap` (a sweep's chunk) it runs the kernel, on a GPU through
Triton and elsewhere in Pallas' interpreter (slow: for tests). Derivatives go
through the XLA step (`custom_jvp`), so tuning through it works unchanged.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.plants import cable_kernels

BLOCK = 128
"""Variants per kernel instance (one per GPU thread with NUM_WARPS = 4)."""
NUM_WARPS = 4
STATE_FIELDS = (3, 4, 3, 3)
"""Scalars of (position, quat, velocity, omega)."""
_BOUNDS = tuple(int(b) for b in np.cumsum((0,) + STATE_FIELDS))
_SLICES = tuple(zip(_BOUNDS[:-1], _BOUNDS[1:]))
"""Each state field's rows [start, stop) in the kernel's input and output."""


def _pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


class _SameOnEveryAxis:
    """A per-axis parameter given as one scalar per variant, inside the kernel: every
    axis index reads the same (BLOCK,) row (`cable_kernels._axis` would otherwise index
    the lanes of the row)."""

    shape, ndim = (cable_kernels.N,), 1

    def __init__(self, row):
        self.row = row

    def __getitem__(self, index):
        return self.row


class _Lanes:
    """A per-variant array parameter inside the kernel: indexing it down to one
    element loads that element's row, a (BLOCK,) vector of lanes."""

    def __init__(self, ref, offset: int, shape: tuple):
        self.ref, self.offset, self.shape = ref, offset, shape
        self.ndim = len(shape)

    def __getitem__(self, index):
        index = index if isinstance(index, tuple) else (index,)
        strides = np.cumprod((1,) + self.shape[::-1])[::-1][1:]
        offset = self.offset + int(sum(int(i) * int(st) for i, st in zip(index, strides)))
        rest = self.shape[len(index):]
        return self.ref[offset, :] if not rest else _Lanes(self.ref, offset, rest)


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


def step_lanes(p, position, quat, velocity, omega, torque, dt: float, substeps: int,
               gyroscopic: int, integrator: int = cable_kernels.RK4, *,
               batched=None, interpret: bool | None = None):
    """`cable_kernels.step` over a batch, as one Pallas kernel.

    Args:
      p: CableRobotParams whose leaves have a leading batch axis where `batched`
        says so; position (n, 3) [m], quat (n, 4), velocity (n, 3) [m/s], omega
        (n, 3) [rad/s], torque (n, 6) [N m] (each batched, or unbatched where
        `batched` says so); dt [s], substeps, gyroscopic, integrator: static.
      batched: (p's tree of bools, then one bool per state argument); None: all.
      interpret: Pallas' interpreter (default: on any backend but a GPU).
    Returns:
      (position, quat, velocity, omega), each (n, k).
    """
    from jax.experimental import pallas as pl

    state = (position, quat, velocity, omega, torque)
    p_paths, p_tree = jax.tree_util.tree_flatten_with_path(p)
    p_leaves = [x for _, x in p_paths]
    per_axis = [jax.tree_util.keystr(k).lstrip(".") in cable_kernels.PER_AXIS_FIELDS
                for k, _ in p_paths]
    if batched is None:
        p_batched, s_batched = [True] * len(p_leaves), [True] * len(state)
    else:
        p_batched, s_batched = jax.tree_util.tree_leaves(batched[0]), list(batched[1:])
    n = next(x.shape[0] for x, b in zip(list(p_leaves) + list(state), p_batched + s_batched)
             if b)
    dtype = jnp.result_type(position)
    lanes = -(-n // BLOCK) * BLOCK
    shapes = [x.shape[1:] if b else x.shape for x, b in zip(p_leaves, p_batched)]
    offsets = np.cumsum([0] + [int(np.prod(s)) for s in shapes])
    params = _batch_last([_columns(x, b, n) for x, b in zip(p_leaves, p_batched)],
                         _pow2(offsets[-1]), lanes, dtype)
    n_state = sum(STATE_FIELDS) + cable_kernels.N
    inputs = _batch_last([_columns(x, b, n) for x, b in zip(state, s_batched)],
                         _pow2(n_state), lanes, dtype)
    n_out = sum(STATE_FIELDS)

    def kernel(params_ref, state_ref, out_ref):
        def view(offset, shape, axis):
            if shape:
                return _Lanes(params_ref, int(offset), tuple(shape))
            row = params_ref[int(offset), :]
            return _SameOnEveryAxis(row) if axis else row

        views = [view(o, s, a) for o, s, a in zip(offsets, shapes, per_axis)]
        pk = jax.tree_util.tree_unflatten(p_tree, views)
        rows = [state_ref[k, :] for k in range(n_state)]
        s = tuple(tuple(rows[a:b]) for a, b in _SLICES)
        tau = tuple(rows[n_out:n_out + cable_kernels.N])
        s = cable_kernels.advance(pk, s, tau, dt / substeps, substeps, gyroscopic, integrator,
                                  loops=True)
        for k, x in enumerate(v for field in s for v in field):
            out_ref[k, :] = jnp.broadcast_to(x, (BLOCK,)).astype(out_ref.dtype)

    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    extra = {}
    if not interpret:
        from jax.experimental.pallas import triton as pltriton

        extra["compiler_params"] = pltriton.CompilerParams(num_warps=NUM_WARPS, num_stages=1)
    spec = lambda rows: pl.BlockSpec((rows, BLOCK), lambda i: (0, i))  # noqa: E731
    out = pl.pallas_call(
        kernel, out_shape=jax.ShapeDtypeStruct((_pow2(n_out), lanes), dtype),
        grid=(lanes // BLOCK,), in_specs=[spec(params.shape[0]), spec(inputs.shape[0])],
        out_specs=spec(_pow2(n_out)), interpret=interpret, **extra)(params, inputs)
    out = out[:n_out, :n].T
    return tuple(out[:, a:b] for a, b in _SLICES)


@functools.lru_cache(maxsize=None)
def _fused(dt: float, substeps: int, gyroscopic: int, integrator: int):
    """The contract's step for one static configuration: XLA on one variant and for
    derivatives, the kernel under vmap."""

    def xla(p, position, quat, velocity, omega, torque):
        return cable_kernels.step(p, position, quat, velocity, omega, torque, dt, substeps,
                                  gyroscopic, integrator)

    @jax.custom_batching.custom_vmap
    def batched(p, position, quat, velocity, omega, torque):
        return xla(p, position, quat, velocity, omega, torque)

    @batched.def_vmap
    def _rule(axis_size, in_batched, p, position, quat, velocity, omega, torque):
        out = step_lanes(p, position, quat, velocity, omega, torque, dt, substeps, gyroscopic,
                         integrator, batched=(in_batched[0], *in_batched[1:]))
        return out, (True,) * 4

    @jax.custom_jvp
    def fused(p, position, quat, velocity, omega, torque):
        return batched(p, position, quat, velocity, omega, torque)

    @fused.defjvp
    def _jvp(primals, tangents):
        return jax.jvp(xla, primals, tangents)

    return fused


def step(p, state, torque: jax.Array, dt: float):
    """`jaxmpc.cable_robot.step` (same contract and arithmetic), as one GPU kernel
    under vmap; state: CableRobotState."""
    out = _fused(float(dt), p.substeps, p.gyroscopic, p.integrator)(
        p, state.position, state.quat, state.velocity, state.angular_velocity, torque)
    return type(state)(*out)


__all__ = ["BLOCK", "step", "step_lanes"]
