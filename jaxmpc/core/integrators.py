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


def rk4(f: Callable[[Y], Y], y: Y, h) -> Y:
    """One classical Runge-Kutta step of y' = f(y) with step h (4th order).

    `y` and `f(y)` are pytrees of the same structure. The four stages run in a
    `lax.scan`, so `f` appears once in the compiled graph: for the cable robot
    this cuts compile time about fourfold.
    """
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(y))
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
