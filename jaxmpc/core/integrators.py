"""Fixed-step integrators on pytrees (jittable, differentiable, no Python state)."""

from __future__ import annotations

from typing import Callable, TypeVar

import jax
import jax.numpy as jnp

Y = TypeVar("Y")

# Classical RK4 as a loop over its stages: stage i evaluates f at
# y0 + STAGE_SHIFT[i] h k_{i-1} and adds STAGE_WEIGHT[i] h k_i to the result.
_STAGE_SHIFT = (0.0, 0.5, 0.5, 1.0)
_STAGE_WEIGHT = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4(f: Callable[[Y], Y], y: Y, h, unroll: bool = False) -> Y:
    """One classical Runge-Kutta step of y' = f(y) with step h (4th order).

    `y` and `f(y)` are pytrees of the same structure. By default the four
    stages run in a `lax.scan`, so `f` appears once in the compiled graph: for
    the cable robot this cuts compile time about fourfold (and unrolled, XLA
    re-fuses cheap chains across stages). `unroll=True` writes the stages out
    (same arithmetic): for a cheap `f` such as the pendulum's it saves the
    loop (on a GPU, a loop iteration is a kernel launch and a host sync).
    """
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(y))
    if unroll:
        acc, k = y, None
        for shift, weight in zip(_STAGE_SHIFT, _STAGE_WEIGHT):
            k = f(y if k is None else _axpy(jnp.asarray(shift, dtype) * h, k, y))
            acc = _axpy(jnp.asarray(weight, dtype) * h, k, acc)
        return acc
    shifts = jnp.asarray(_STAGE_SHIFT, dtype)
    weights = jnp.asarray(_STAGE_WEIGHT, dtype)

    def stage(carry, coeffs):
        acc, k_prev = carry
        shift, weight = coeffs
        k = f(_axpy(shift * h, k_prev, y))
        return (_axpy(weight * h, k, acc), k), None

    zeros = jax.tree_util.tree_map(jnp.zeros_like, y)
    (out, _), _ = jax.lax.scan(stage, (y, zeros), (shifts, weights))
    return out
