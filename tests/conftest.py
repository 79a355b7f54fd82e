"""Numerical checks run in float64 (design.md); the float32 default is exercised
by the tests that say so explicitly."""

import os

import jax

# One CPU device in the test processes, as before the CLI learnt to split the CPU
# (`jaxmpc.core.devices`); the tests that need several ask for them.
os.environ.setdefault("JAXMPC_CPU_DEVICES", "1")

jax.config.update("jax_enable_x64", True)
