"""Fixed-step integrators on pytrees (jittable, differentiable, no Python state)."""

from __future__ import annotations

from typing import Callable, TypeVar

import jax

Y = TypeVar("Y")


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


def rk4(f: Callable[[Y], Y], y: Y, h) -> Y:
    """One classical Runge-Kutta step of y' = f(y) with step h (4th order).

    `y` and `f(y)` are pytrees of the same structure.
    """
    k1 = f(y)
    k2 = f(_axpy(h / 2, k1, y))
    k3 = f(_axpy(h / 2, k2, y))
    k4 = f(_axpy(h, k3, y))
    incr = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
    return _axpy(h, incr, y)
