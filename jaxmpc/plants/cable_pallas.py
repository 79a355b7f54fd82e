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

from jaxmpc.plants import cable_kernels, cable_lanes

BLOCK = 128
"""Variants per kernel instance (one per GPU thread with NUM_WARPS = 4)."""
NUM_WARPS = 4


def _pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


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

    layout, params, inputs, n = cable_lanes.pack(
        p, (position, quat, velocity, omega, torque), batched, BLOCK, _pow2)
    dtype = inputs.dtype
    lanes = inputs.shape[1]
    n_out = cable_lanes.N_STATE

    def kernel(params_ref, state_ref, out_ref):
        pk, s, tau = cable_lanes.unpack(layout, params_ref, state_ref)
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
    return cable_lanes.fields(out, n)


@functools.lru_cache(maxsize=None)
def _fused(dt: float, substeps: int, gyroscopic: int, integrator: int):
    """The contract's step for one static configuration: XLA on one variant and for
    derivatives, the kernel under vmap."""

    def xla(p, position, quat, velocity, omega, torque):
        return cable_kernels.step(p, position, quat, velocity, omega, torque, dt, substeps,
                                  gyroscopic, integrator)

    def lanes(*args, batched):
        return step_lanes(*args, dt, substeps, gyroscopic, integrator, batched=batched)

    return cable_lanes.fused(xla, lanes)


def step(p, state, torque: jax.Array, dt: float):
    """`jaxmpc.cable_robot.step` (same contract and arithmetic), as one GPU kernel
    under vmap; state: CableRobotState."""
    out = _fused(float(dt), p.substeps, p.gyroscopic, p.integrator)(
        p, state.position, state.quat, state.velocity, state.angular_velocity, torque)
    return type(state)(*out)


__all__ = ["BLOCK", "step", "step_lanes"]
