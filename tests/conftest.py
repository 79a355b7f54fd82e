"""Numerical checks run in float64 (design.md); the float32 default is exercised
by the tests that say so explicitly."""

import jax

jax.config.update("jax_enable_x64", True)
