"""`jaxmpc.core.batching`: a batch run in sequential slices equals one vmap."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import rollout as ro
from jaxmpc.core import batching


@pytest.mark.parametrize("n, width", [(7, 3), (8, 4), (5, 5), (2, 16), (9, 1)])
def test_every_row_comes_back_in_its_place(n, width):
    # Rows of unequal count (7 in slices of at most 3: 3 slices of 3, 2 rows of padding)
    # and a pytree in and out.
    x = {"a": jnp.arange(n, dtype=float), "b": jnp.arange(2 * n, dtype=float).reshape(n, 2)}
    f = lambda d: {"s": d["a"] + d["b"].sum(), "m": d["b"] * d["a"]}  # noqa: E731
    got = jax.jit(batching.vmap_in_slices(f, width))(x)
    want = jax.vmap(f)(x)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k])
        assert got[k].shape == want[k].shape


def test_a_sliced_robot_rollout_equals_one_vmap():
    # The workload slices are for: the robot's position MPC closed loop, float64.
    cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc", duration=0.06)
    base = ro.default_scenario(cfg)
    masses = jnp.linspace(0.9, 1.1, 5) * base.plant.mass
    scenarios = jax.vmap(lambda m: base._replace(plant=dataclasses.replace(base.plant, mass=m)))(
        masses)
    sliced = batching.batched_program(lambda s: ro.rollout(cfg, s), width=2)(scenarios)
    whole = jax.jit(jax.vmap(lambda s: ro.rollout(cfg, s)))(scenarios)
    # Same arithmetic per row, but a shorter batch may vectorise differently: float64
    # ulps of O(1) rad angles, grown over 30 closed-loop periods and read relative to
    # errors of a few mrad (measured 7e-12): 1e-9.
    for a, b in zip(jax.tree_util.tree_leaves(sliced), jax.tree_util.tree_leaves(whole)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)


def test_the_width_comes_from_the_environment_else_the_platform(monkeypatch):
    monkeypatch.delenv("JAXMPC_VMAP_WIDTH", raising=False)
    assert batching.default_width("cpu") == batching.DEFAULT_CPU_WIDTH
    assert batching.default_width("gpu") is None
    for value, width in (("off", None), ("0", None), ("64", 64), (" 8 ", 8)):
        monkeypatch.setenv("JAXMPC_VMAP_WIDTH", value)
        assert batching.default_width("cpu") == width
        assert batching.default_width("gpu") == width


@pytest.mark.parametrize("value", ["wide", "-1", str(batching.MAX_WIDTH + 1)])
def test_a_bad_width_is_refused_by_name(monkeypatch, value):
    monkeypatch.setenv("JAXMPC_VMAP_WIDTH", value)
    with pytest.raises(ValueError, match=r"JAXMPC_VMAP_WIDTH.*'off'"):
        batching.default_width()
    with pytest.raises(ValueError, match="width"):
        batching.vmap_in_slices(lambda x: x, 0)
