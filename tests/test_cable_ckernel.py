"""The robot's plant step as one C++ kernel (backend "cpu_kernel") equals the XLA step
(float64), batched or not, per-variant parameters or shared, with and without the
tensions; derivatives go through XLA; a closed loop on "cpu_kernel" equals one on "jax";
the generator prints a function exactly and refuses what it cannot print."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot as cr
from jaxmpc import rollout as ro
from jaxmpc.core import ckernel
from jaxmpc.plants import cable_ckernel

jax.config.update("jax_enable_x64", True)

pytestmark = pytest.mark.skipif(not ckernel.available(),
                                reason="no C++ compiler: the cpu_kernel backend is unavailable")

# The kernel runs the same scalar code (cable_kernels.advance) with the RK4 stages written
# out instead of scanned, compiled without FMA contraction or reassociation: the same
# operations in the same order, so equal up to a few ulps of the state (~1e-16 m) where
# XLA orders or fuses a step differently. Tensions are ~1 N and pass through more
# operations: 1e-13 N.
SAME_CODE_ATOL = 1e-14
TENSION_ATOL = 1e-13
N = 5  # variants: fewer than one vector (W = 8), so the padding lanes are exercised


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


def _close(a, b, atol=SAME_CODE_ATOL):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)


def test_kernel_equals_the_xla_step(batch):
    p, s, tau, mass = batch
    for ps in (p, dataclasses.replace(p, integrator=1, substeps=3)):  # RK4 x 2; Euler x 3
        shared = lambda step, ps=ps: jax.jit(jax.vmap(lambda s, t: step(ps, s, t, 2e-3)))  # noqa: E731
        _close(shared(cable_ckernel.step)(s, tau), shared(cr.step)(s, tau))
    # Per variant: the mass, one pulley radius (a per-axis parameter given as a scalar)
    # and six viscous frictions (one per axis); with the tensions of the first evaluation.
    radius = p.pulley_radius * (mass / p.mass)
    friction = p.viscous_friction * jnp.linspace(0.5, 1.5, 6)[None, :] * (mass / p.mass)[:, None]
    per_variant = lambda step: jax.jit(jax.vmap(  # noqa: E731
        lambda m, r, f, s, t: step(dataclasses.replace(p, mass=m, pulley_radius=r,
                                                       viscous_friction=f), s, t, 2e-3)))
    args = (mass, radius, friction, s, tau)
    _close(per_variant(cable_ckernel.step)(*args), per_variant(cr.step)(*args))
    (s1, t1), (s2, t2) = (per_variant(cable_ckernel.step_with_tensions)(*args),
                          per_variant(cr.step_with_tensions)(*args))
    _close(s1, s2)
    _close(t1, t2, TENSION_ATOL)
    one = jax.tree_util.tree_map(lambda x: x[0], s)  # unbatched: the XLA step itself
    unbatched = lambda step: jax.jit(lambda s, t: step(p, s, t, 2e-3))  # noqa: E731
    _close(unbatched(cable_ckernel.step)(one, tau[0]), unbatched(cr.step)(one, tau[0]))


def test_gradients_go_through_the_xla_step(batch):
    p, s, tau, mass = batch
    p = dataclasses.replace(p, integrator=1, substeps=1)  # one evaluation: a short compile

    def loss(step, m):
        out = jax.vmap(lambda mm, s, t: step(dataclasses.replace(p, mass=mm), s, t, 2e-3))(
            m, s, tau)
        return jnp.sum(out.position ** 2) + jnp.sum(out.angular_velocity)

    g = jax.jit(jax.grad(lambda m: loss(cable_ckernel.step, m)))(mass)
    np.testing.assert_allclose(g, jax.jit(jax.grad(lambda m: loss(cr.step, m)))(mass),
                               rtol=1e-12)


def test_closed_loop_on_cpu_kernel_equals_jax():
    # 0.1 s of the position PID (the plant is what differs; the PID compiles in a
    # fraction of the MPC's time) on two variants of different mass: every metric within
    # 1e-9 relative (the plant steps differ by round-off, which the quantised encoders
    # could amplify only by flipping a count: none flips on this run).
    results = {}
    for backend in ("jax", "cpu_kernel"):
        cfg = ro.LoopConfig(plant="cable_robot", task="position", controller="pid",
                            duration=0.1, backend=backend)
        sc = ro.default_scenario(cfg)
        batched = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), sc)
        batched = batched._replace(plant=dataclasses.replace(
            batched.plant, mass=batched.plant.mass * jnp.asarray([1.0, 1.1])))
        results[backend] = jax.jit(jax.vmap(lambda s, cfg=cfg: ro.rollout(cfg, s)))(batched)
    for a, b in zip(jax.tree_util.tree_leaves(results["jax"]),
                    jax.tree_util.tree_leaves(results["cpu_kernel"])):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-9,
                                   atol=1e-12)


def test_generator_prints_a_function_exactly_and_names_what_it_cannot():
    # The same float64 operations, so bit for bit (compiled without contraction).
    def f(a, b):
        x = a[0, :] * b[1, :] + jnp.sqrt(a[1, :] ** 2 + 1.0)
        y = jnp.where(x > 2.0, x, -x) / b[0, :]
        return jnp.stack([x, y, jnp.maximum(x, y), jnp.abs(y), (x > 2.0).astype(x.dtype)])

    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 3, (2, 16)), rng.uniform(0.5, 1.5, (2, 16))
    out = jax.jit(ckernel.kernel(f, (2, 2), np.float64))(a, b)
    ref = jax.vmap(lambda a, b: f(a[:, None], b[:, None])[:, 0], in_axes=(1, 1), out_axes=1)(a, b)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(ref))
    with pytest.raises(ckernel.Unsupported, match="'sin'"):
        ckernel.source(lambda a: jnp.sin(a), (1,), np.float64)
    with pytest.raises(ValueError, match="dtype"):
        ckernel.source(lambda a: a, (1,), np.int32)


def test_cpu_kernel_backend_is_for_the_robot_only():
    with pytest.raises(ValueError, match="'cpu_kernel' exists for"):
        ro.LoopConfig(plant="pendulum", task="velocity", backend="cpu_kernel")


def test_kernel_under_an_outer_vmap():
    # A screening vmaps candidates over a vmap of variants: the kernel then runs once per
    # leading index (`vmap_method="broadcast_all"`), the same arithmetic: bit for bit.
    def f(a):
        return jnp.stack([a[0, :] * a[1, :] + 1.0, a[0, :] / a[1, :]])

    k = ckernel.kernel(f, (2,), np.float64)
    x = np.random.default_rng(1).uniform(0.5, 2.0, (3, 2, 8))
    np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(k))(x)),
                                  np.stack([np.asarray(k(xi)) for xi in x]))
