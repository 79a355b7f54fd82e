"""The fused Pallas plant step equals the XLA one (float64, Pallas' interpreter on the CPU),
batched or not, per-variant parameters or shared; derivatives go through XLA; a closed loop
on backend 'pallas' equals one on 'jax'; the backend is refused for the pendulum."""

from __future__ import annotations

import jax
import pytest

from fastjit import compiled
import plant_kernels

from jaxmpc import rollout as ro
from jaxmpc import sweep
from jaxmpc.io.schema import SpecError
from jaxmpc.plants import cable_pallas

jax.config.update("jax_enable_x64", True)

# The kernel runs the same scalar code (cable_kernels.advance) with the RK4 stages written
# out instead of scanned: the same operations in the same order, so equal up to the
# compiler's contraction of a*b+c (round-off of a few ulps of the state, ~1e-16 m).
SAME_CODE_ATOL = 1e-14
N = 5  # variants: fewer than one kernel block (BLOCK = 128), so the padding is exercised


@pytest.fixture(scope="module")
def batch():
    return plant_kernels.batch(N)


def test_kernel_equals_the_xla_step(batch):
    # Pallas' interpreter makes a large CPU program: compiled with XLA's fast options.
    plant_kernels.check_step_equals_xla(cable_pallas.step, batch, compiled, SAME_CODE_ATOL)


def test_gradients_go_through_the_xla_step(batch):
    plant_kernels.check_gradients_are_xla(cable_pallas.step, batch)


def test_closed_loop_on_pallas_equals_jax():
    r = plant_kernels.closed_loops(("jax", "pallas"), compiled, "mpc", 0.02)
    plant_kernels.check_same_metrics(r["jax"], r["pallas"])


def test_pallas_backend_is_for_the_robot_only():
    with pytest.raises(ValueError, match="'pallas' exists for"):
        ro.LoopConfig(plant="pendulum", task="velocity", backend="pallas")
    spec = """
[sweep]
name = "p"
plant = "pendulum"
backend = "pallas"
task = "velocity"
duration = 0.1
controllers = ["mpc"]
"""
    import tomllib

    with pytest.raises(SpecError, match="sweep.backend"):
        sweep.parse_spec(tomllib.loads(spec), spec)
