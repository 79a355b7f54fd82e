"""Elementwise functions that XLA:CPU evaluates slowly, written in plain arithmetic.

Why: XLA:CPU's float32 sine costs about 5.5 ns an element on this project's CPU against
0.9 ns for NumPy's (`benchmarks/trig_cost.py`), and it made the JAX pendulum plant slower
than NumPy from batch 4,096 (eight sines a control period; the plant without them ran 12x
faster). The polynomial below is about 10x cheaper than `jnp.sin` there, at NumPy's accuracy.
float64 keeps `jnp.sin`: the MuJoCo cross-checks hold to 1e-15 and this polynomial is a
float32 one.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# Cody-Waite: pi/2 in three float32 parts whose products with a quadrant count k < 2^13 are
# exact, so x - k pi/2 loses no digits for |x| <= SIN_POLY32_MAX_ABS.
_PIO2 = (np.float32(1.5703125), np.float32(4.837512969970703125e-4),
         np.float32(7.54978995489188216e-8))
SIN_POLY32_MAX_ABS = 1.0e4  # [rad]; the plants' angles stay within a few hundred
# Cephes sinf / cosf minimax coefficients on |r| <= pi/4.
_SIN = (np.float32(-1.6666654611e-1), np.float32(8.3321608736e-3), np.float32(-1.9515295891e-4))
_COS = (np.float32(4.166664568298827e-2), np.float32(-1.388731625493765e-3),
        np.float32(2.443315711809948e-5))


def sin_poly32(x):
    """sin(x) for float32 x (any shape) in jnp arithmetic: x = k pi/2 + r, |r| <= pi/4,
    then the sine or cosine polynomial of r by the quadrant k mod 4. Within 2 ulp of the
    true sine for |x| <= SIN_POLY32_MAX_ABS, or 1e-11 absolute near its zeros
    (tests/test_fastmath.py). Differentiable: k is piecewise constant, so d/dx is the
    polynomial's derivative in r."""
    k = jnp.round(x * np.float32(2 / np.pi))
    r = x - k * _PIO2[0]
    r = r - k * _PIO2[1]
    r = r - k * _PIO2[2]
    z = r * r
    s = r + r * z * (_SIN[0] + z * (_SIN[1] + z * _SIN[2]))
    c = np.float32(1.0) - np.float32(0.5) * z + z * z * (_COS[0] + z * (_COS[1] + z * _COS[2]))
    quadrant = k.astype(jnp.int32) & 3
    v = jnp.where((quadrant & 1) == 1, c, s)
    return jnp.where(quadrant >= 2, -v, v)


def sin(x):
    """sin(x), same shape and dtype as `jnp.sin(x)`: `sin_poly32` for float32 x, `jnp.sin`
    for every other dtype (float64 above all; the polynomial's float32 constants would
    promote a narrower float to float32)."""
    x = jnp.asarray(x)
    return sin_poly32(x) if x.dtype == jnp.float32 else jnp.sin(x)
