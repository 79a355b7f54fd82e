"""The float32 sine against the true sine (float64 reference), and its dispatch."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.core import fastmath

# NumPy's own float32 sine is 1.41 ulp at worst on uniform points (benchmarks/trig_cost.py):
# 2 ulp allows the polynomial's 1.54 measured there.
SIN_ULP_TOL = 2.0
# Near a zero of the sine (x near k pi) a result's ulp shrinks with it, and the three-part
# pi/2 leaves up to 14 of those ulps: 3e-15 absolute at x = 3 pi, 3e-12 measured at
# x = -2755.18. The float32 angle's own rounding is ulp(x)/2: 5e-7 at 3 pi, 1.2e-4 at 2755,
# so an absolute 1e-11 is immaterial.
SIN_ATOL = 1e-11
GRAD_ATOL = 1e-6  # float32 derivative of the polynomial against cos: ~8 ulp of max |cos| = 1


def _points():
    rng = np.random.default_rng(0)
    # Quadrant boundaries, where the branch switches, and their float32 neighbours.
    edges = (np.arange(-64, 65) * (np.pi / 4)).astype(np.float32)
    return np.concatenate([rng.uniform(-20, 20, 200_000).astype(np.float32),
                           rng.uniform(-1e4, 1e4, 50_000).astype(np.float32),
                           edges, np.nextafter(edges, np.float32(0)),
                           np.nextafter(edges, np.float32(np.inf)),
                           np.linspace(-1e-3, 1e-3, 1001).astype(np.float32)])


def test_sin_poly32_is_within_two_ulp_of_the_true_sine_away_from_its_zeros():
    x = _points()
    got = np.asarray(jax.jit(fastmath.sin_poly32)(jnp.asarray(x)), np.float64)
    ref = np.sin(x.astype(np.float64))
    ulp = np.spacing(np.abs(ref).astype(np.float32)).astype(np.float64)
    assert np.all(np.abs(got - ref) <= np.maximum(SIN_ULP_TOL * ulp, SIN_ATOL))


def test_sin_poly32_derivative_is_the_cosine():
    x = jnp.asarray(_points()[:20_000])
    d = jax.vmap(jax.grad(fastmath.sin_poly32))(x)
    np.testing.assert_allclose(np.asarray(d), np.cos(np.asarray(x, np.float64)), atol=GRAD_ATOL)


def test_sin_is_the_polynomial_in_float32_and_jnp_sin_otherwise():
    x64 = jnp.linspace(-7.0, 7.0, 101, dtype=jnp.float64)  # the suite runs with x64 on
    assert fastmath.sin(x64).dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(fastmath.sin(x64)), np.asarray(jnp.sin(x64)))
    x32 = jnp.linspace(-7.0, 7.0, 101, dtype=jnp.float32)
    assert fastmath.sin(x32).dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(fastmath.sin(x32)),
                                  np.asarray(fastmath.sin_poly32(x32)))
    x16 = x32.astype(jnp.bfloat16)
    assert fastmath.sin(x16).dtype == jnp.bfloat16
