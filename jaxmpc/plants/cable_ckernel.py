"""The cable robot's plant step as one C++ kernel on the CPU, for batches.

Why: under `vmap`, XLA:CPU runs one plant evaluation of `cable_kernels` as many
small fusions, each loading and storing its operands for the whole batch, and
re-fusion repeats shared work (docs/issue13.md: the robot's closed loop stayed at
8-9x MuJoCo C on this project's CPU, short of 10x, with the plant step about 45 %
of a control period). `jaxmpc.core.ckernel` prints the very functions of
`cable_kernels` (`advance`, substeps and RK4 stages written out) as straight-line
C++ on vectors of `ckernel.W` variants, so one variant's working set stays in
registers, and calls it through XLA's FFI.

Use: `step` and `step_with_tensions` have the plant contract's signatures. On one
variant they are the XLA step; under `vmap` (a sweep's chunk) they run the kernel.
Derivatives go through the XLA step (`custom_jvp`), so tuning through them works
unchanged. The kernel needs a C++ compiler (`ckernel.available`); it runs on the
CPU only. Select it with `backend = "cpu_kernel"` in a spec or
`jaxmpc sweep --backend cpu_kernel`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxmpc.core import ckernel
from jaxmpc.plants import cable_kernels, cable_lanes


@functools.lru_cache(maxsize=None)
def _kernel(layout: cable_lanes.Layout, dt: float, substeps: int, gyroscopic: int,
            integrator: int, tensions: bool, dtype):
    """The compiled kernel of one static configuration: (params, inputs) -> outputs,
    batch-last; outputs the state's 13 rows, then with `tensions` the 6 tensions."""

    def one_variant(params, inputs):  # (rows, 1) each: one variant's scalars
        pk, s, tau = cable_lanes.unpack(layout, params, inputs)
        out = cable_kernels.advance(pk, s, tau, dt / substeps, substeps, gyroscopic, integrator,
                                    tensions=tensions, stages="unrolled")
        s, t = out if tensions else (out, None)
        rows = [v for field in s for v in field]
        if tensions:
            rows += [t[i] for i in range(cable_kernels.N)]
        return jnp.stack(rows)

    return ckernel.kernel(one_variant, (layout.rows, cable_lanes.N_INPUT), dtype)


def step_lanes(p, position, quat, velocity, omega, torque, dt: float, substeps: int,
               gyroscopic: int, integrator: int = cable_kernels.RK4, tensions: bool = False,
               *, batched=None):
    """`cable_kernels.step` over a batch, as one C++ kernel (arguments as
    `cable_pallas.step_lanes`). Returns (position, quat, velocity, omega), each
    (n, k); with `tensions`, (that, the tensions (n, 6) [N] at the start)."""
    layout, params, inputs, n = cable_lanes.pack(
        p, (position, quat, velocity, omega, torque), batched, ckernel.W)
    out = _kernel(layout, dt, substeps, gyroscopic, integrator, tensions,
                  jnp.dtype(inputs.dtype))(params, inputs)
    s = cable_lanes.fields(out, n)
    if not tensions:
        return s
    return s, out[cable_lanes.N_STATE:cable_lanes.N_STATE + cable_kernels.N, :n].T


@functools.lru_cache(maxsize=None)
def _fused(dt: float, substeps: int, gyroscopic: int, integrator: int, tensions: bool):
    def xla(p, position, quat, velocity, omega, torque):
        return cable_kernels.step(p, position, quat, velocity, omega, torque, dt, substeps,
                                  gyroscopic, integrator, tensions=tensions)

    def lanes(*args, batched):
        return step_lanes(*args, dt, substeps, gyroscopic, integrator, tensions, batched=batched)

    return cable_lanes.fused(xla, lanes)


def _args(state, torque):
    return state.position, state.quat, state.velocity, state.angular_velocity, torque


def step(p, state, torque: jax.Array, dt: float):
    """`jaxmpc.cable_robot.step` (same contract and arithmetic), as one CPU kernel
    under vmap; state: CableRobotState."""
    out = _fused(float(dt), p.substeps, p.gyroscopic, p.integrator, False)(p, *_args(state, torque))
    return type(state)(*out)


def step_with_tensions(p, state, torque: jax.Array, dt: float):
    """`jaxmpc.cable_robot.step_with_tensions`, as one CPU kernel under vmap."""
    s, t = _fused(float(dt), p.substeps, p.gyroscopic, p.integrator, True)(
        p, *_args(state, torque))
    return type(state)(*s), t


__all__ = ["step", "step_lanes", "step_with_tensions"]
