"""Shared checks of the robot's fused plant steps (not a test file).

`tests/test_cable_pallas.py` (the Pallas GPU kernel, in its interpreter) and
`tests/test_cable_ckernel.py` (the C++ CPU kernel) check the same contract: under vmap
the fused step equals the XLA step `cable_robot.step`, with shared and per-variant
parameters and unbatched; its gradients are the XLA step's; a closed loop on its backend
equals one on "jax". Float64 (the test files enable it).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot as cr
from jaxmpc import rollout as ro


def batch(n: int):
    """(params, n random plant states, torques (n, 6), per-variant masses (n,))."""
    p = cr.default_params()
    rng = np.random.default_rng(5)
    c = jnp.asarray(np.column_stack([rng.uniform(-0.15, 0.15, (n, 2)), rng.uniform(0.4, 1.4, n)]))
    q = jax.vmap(cr.quat_exp)(jnp.asarray(rng.normal(scale=0.08, size=(n, 3))))
    v = jnp.asarray(rng.normal(scale=0.5, size=(n, 3)))
    w = jnp.asarray(rng.normal(scale=1.0, size=(n, 3)))
    tau = jnp.asarray(rng.uniform(-0.6, 0.0, (n, 6)))
    # Per-variant values differ from lane to lane, so that a kernel reading a parameter
    # from the wrong lane fails the comparison.
    mass = p.mass * jnp.asarray(1 + rng.uniform(-0.3, 0.3, n))
    return p, cr.CableRobotState(c, q, v, w), tau, mass


def close(a, b, atol: float):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol)


def check_step_equals_xla(step, data, compile_fn, atol: float):
    """`step` against `cr.step`: RK4 x 2 and Euler x 3 with shared parameters; per
    variant the mass, one pulley radius (a per-axis parameter given as a scalar) and six
    viscous frictions (one per axis); unbatched. compile_fn(fn, *args) -> callable."""
    p, s, tau, mass = data
    for ps in (p, dataclasses.replace(p, integrator=1, substeps=3)):
        shared = lambda f, ps=ps: compile_fn(jax.vmap(  # noqa: E731
            lambda s, t: f(ps, s, t, 2e-3)), s, tau)
        close(shared(step)(s, tau), shared(cr.step)(s, tau), atol)
    args = per_variant_args(data)
    close(per_variant(step, p, compile_fn, args)(*args),
          per_variant(cr.step, p, compile_fn, args)(*args), atol)
    one = jax.tree_util.tree_map(lambda x: x[0], s)  # unbatched: the XLA step itself
    unbatched = lambda f: jax.jit(lambda s, t: f(p, s, t, 2e-3))  # noqa: E731
    close(unbatched(step)(one, tau[0]), unbatched(cr.step)(one, tau[0]), atol)


def per_variant_args(data) -> tuple:
    """(mass, pulley radius, viscous frictions (n, 6), states, torques), per variant."""
    p, s, tau, mass = data
    radius = p.pulley_radius * (mass / p.mass)
    friction = p.viscous_friction * jnp.linspace(0.5, 1.5, 6)[None, :] * (mass / p.mass)[:, None]
    return mass, radius, friction, s, tau


def per_variant(step, p, compile_fn, args):
    """`step` vmapped over per_variant_args (compiled by compile_fn)."""
    return compile_fn(jax.vmap(
        lambda m, r, f, s, t: step(dataclasses.replace(p, mass=m, pulley_radius=r,
                                                       viscous_friction=f), s, t, 2e-3)), *args)


def check_gradients_are_xla(step, data):
    """d/d(mass) of a loss through `step` equals it through `cr.step` (1e-12 relative)."""
    p, s, tau, mass = data
    p = dataclasses.replace(p, integrator=1, substeps=1)  # one evaluation: a short compile

    def loss(f, m):
        out = jax.vmap(lambda mm, s, t: f(dataclasses.replace(p, mass=mm), s, t, 2e-3))(
            m, s, tau)
        return jnp.sum(out.position ** 2) + jnp.sum(out.angular_velocity)

    g = jax.jit(jax.grad(lambda m: loss(step, m)))(mass)
    np.testing.assert_allclose(g, jax.jit(jax.grad(lambda m: loss(cr.step, m)))(mass),
                               rtol=1e-12)


def closed_loops(backends, compile_fn, controller: str, duration: float, masses=(1.0, 1.0)):
    """{backend: Metrics} of one short position closed loop per backend, two variants
    (plant mass scaled by `masses`)."""
    out = {}
    for backend in backends:
        cfg = ro.LoopConfig(plant="cable_robot", task="position", controller=controller,
                            duration=duration, backend=backend)
        sc = ro.default_scenario(cfg)
        b = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), sc)
        b = b._replace(plant=dataclasses.replace(b.plant, mass=b.plant.mass * jnp.asarray(masses)))
        out[backend] = compile_fn(jax.vmap(lambda s, cfg=cfg: ro.rollout(cfg, s)), b)(b)
    return out


def check_same_metrics(a, b):
    """Every metric within 1e-9 relative (1e-12 absolute)."""
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-9,
                                   atol=1e-12)
