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


def rk4(f: Callable[[Y], Y], y: Y, h, stages: str = "scan", has_aux: bool = False):
    """One classical Runge-Kutta step of y' = f(y) with step h (4th order).

    `y` and `f(y)` are pytrees of the same structure. With `has_aux`, f returns
    (f(y), aux) and rk4 returns (the step, aux of the first stage): the first stage
    evaluates f at y itself, so what else that evaluation gives (the robot's cable
    tensions) comes at no second evaluation ("scan" and "unrolled"). `stages` says how the four
    stages are written (same arithmetic in each):
      "scan" (default): a `lax.scan` over the stage coefficients, so `f` appears once
        in the compiled graph: for the cable robot this cuts compile time about
        fourfold (and unrolled, XLA re-fuses cheap chains across stages);
      "unrolled": written out: for a cheap `f` such as the pendulum's it saves the
        loop (on a GPU, a loop iteration is a kernel launch and a host sync);
      "fori": a `lax.fori_loop` whose coefficients are selected from the stage index
        (no stacked arrays): the form a Pallas GPU kernel can lower (`cable_pallas`).
    """
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(y))
    fa = f if has_aux else (lambda x: (f(x), None))
    if stages == "unrolled":
        acc, k, first = y, None, None
        for i, (shift, weight) in enumerate(zip(_STAGE_SHIFT, _STAGE_WEIGHT)):
            k, aux = fa(y if k is None else _axpy(jnp.asarray(shift, dtype) * h, k, y))
            if i == 0:
                first = aux
            acc = _axpy(jnp.asarray(weight, dtype) * h, k, acc)
        return (acc, first) if has_aux else acc
    zeros = jax.tree_util.tree_map(jnp.zeros_like, y)

    def stage(carry, coeffs):
        acc, k_prev = carry
        shift, weight = coeffs
        k, aux = fa(_axpy(shift * h, k_prev, y))
        return (_axpy(weight * h, k, acc), k), aux

    if stages == "fori":
        if has_aux:
            raise ValueError("rk4: has_aux needs stages 'scan' or 'unrolled', not 'fori'")

        def indexed(i, carry):
            # The coefficients as exact polynomials of the stage index t = 0..3 (Pallas'
            # Triton lowering takes no booleans here): middle(t) = 0, 1, 1, 0 and
            # last(t) = 0, 0, 0, 1, so shift = 0, 1/2, 1/2, 1 and weight = 1/6, 1/3, 1/3, 1/6.
            t = i.astype(dtype)
            middle = t * (3.0 - t) * 0.5
            last = t * (t - 1.0) * (t - 2.0) * (1.0 / 6.0)
            return stage(carry, (0.5 * middle + last, (1.0 + middle) / 6.0))[0]

        return jax.lax.fori_loop(0, len(_STAGE_SHIFT), indexed, (y, zeros))[0]
    if stages != "scan":
        raise ValueError(f"stages: got {stages!r}; expected 'scan', 'unrolled' or 'fori'")
    shifts = jnp.asarray(_STAGE_SHIFT, dtype)
    weights = jnp.asarray(_STAGE_WEIGHT, dtype)
    (out, _), auxs = jax.lax.scan(stage, (y, zeros), (shifts, weights))
    if has_aux:
        return out, jax.tree_util.tree_map(lambda a: a[0], auxs)
    return out
