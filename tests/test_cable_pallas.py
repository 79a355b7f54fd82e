"""The fused Pallas plant step equals the XLA one (float64, Pallas' interpreter on the CPU),
batched or not, per-variant parameters or shared; derivatives go through XLA; a closed loop
on backend 'pallas' equals one on 'jax'; the backend is refused for the pendulum."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fastjit import compiled

from jaxmpc import cable_robot as cr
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
    p = cr.default_params()
    rng = np.random.default_rng(5)
    c = jnp.asarray(np.column_stack([rng.uniform(-0.15, 0.15, (N, 2)), rng.uniform(0.4, 1.4, N)]))
    q = jax.vmap(cr.quat_exp)(jnp.asarray(rng.normal(scale=0.08, size=(N, 3))))
    v = jnp.asarray(rng.normal(scale=0.5, size=(N, 3)))
    w = jnp.asarray(rng.normal(scale=1.0, size=(N, 3)))
    tau = jnp.asarray(rng.uniform(-0.6, 0.0, (N, 6)))
    # Per-variant values differ from lane to lane, so that a kernel reading a parameter
    # from the wrong lane fails the comparison.
    mass = p.mass * jnp.asarray(1 + rng.uniform(-0.3, 0.3, N))
    return p, cr.CableRobotState(c, q, v, w), tau, mass


def _close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=SAME_CODE_ATOL)


def test_kernel_equals_the_xla_step(batch):
    p, s, tau, mass = batch
    # Pallas' interpreter makes a large CPU program: compiled with XLA's fast options.
    for ps in (p, dataclasses.replace(p, integrator=1, substeps=3)):  # RK4 x 2; Euler x 3
        shared = lambda step, ps=ps: compiled(jax.vmap(  # noqa: E731
            lambda s, t: step(ps, s, t, 2e-3)), s, tau)
        _close(shared(cable_pallas.step)(s, tau), shared(cr.step)(s, tau))
    # Per variant: the mass, one pulley radius (a per-axis parameter given as a scalar)
    # and six viscous frictions (one per axis).
    radius = p.pulley_radius * (mass / p.mass)
    friction = p.viscous_friction * jnp.linspace(0.5, 1.5, 6)[None, :] * (mass / p.mass)[:, None]
    per_variant = lambda step: compiled(jax.vmap(  # noqa: E731
        lambda m, r, f, s, t: step(dataclasses.replace(p, mass=m, pulley_radius=r,
                                                       viscous_friction=f), s, t, 2e-3)),
        mass, radius, friction, s, tau)
    _close(per_variant(cable_pallas.step)(mass, radius, friction, s, tau),
           per_variant(cr.step)(mass, radius, friction, s, tau))
    one = jax.tree_util.tree_map(lambda x: x[0], s)  # unbatched: the XLA step itself
    unbatched = lambda step: jax.jit(lambda s, t: step(p, s, t, 2e-3))  # noqa: E731
    _close(unbatched(cable_pallas.step)(one, tau[0]), unbatched(cr.step)(one, tau[0]))


def test_gradients_go_through_the_xla_step(batch):
    p, s, tau, mass = batch
    p = dataclasses.replace(p, integrator=1, substeps=1)  # one evaluation: a short compile

    def loss(step, m):
        out = jax.vmap(lambda mm, s, t: step(dataclasses.replace(p, mass=mm), s, t, 2e-3))(
            m, s, tau)
        return jnp.sum(out.position ** 2) + jnp.sum(out.angular_velocity)

    g = jax.jit(jax.grad(lambda m: loss(cable_pallas.step, m)))(mass)
    np.testing.assert_allclose(g, jax.jit(jax.grad(lambda m: loss(cr.step, m)))(mass),
                               rtol=1e-12)


def test_closed_loop_on_pallas_equals_jax():
    results = {}
    for backend in ("jax", "pallas"):
        cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="mpc",
                            duration=0.02, backend=backend)
        sc = ro.default_scenario(cfg)
        batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), sc)
        results[backend] = compiled(jax.vmap(lambda s, cfg=cfg: ro.rollout(cfg, s)),
                                    batched)(batched)
    for a, b in zip(jax.tree_util.tree_leaves(results["jax"]),
                    jax.tree_util.tree_leaves(results["pallas"])):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-9,
                                   atol=1e-12)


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
