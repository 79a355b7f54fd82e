"""The unrolled cable-robot kernels equal the array/jvp reference versions (float64)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot as cr

jax.config.update("jax_enable_x64", True)

# Both compute the same maths in a different order of operations (closed-form
# Kdot xdot instead of jvp, 1/d multiplications in the Cholesky): round-off only.
SAME_MATHS_RTOL = 1e-12
N = 8  # random states


@pytest.fixture(scope="module")
def batch():
    p = cr.default_params()
    rng = np.random.default_rng(11)
    c = jnp.asarray(np.column_stack([rng.uniform(-0.15, 0.15, N), rng.uniform(-0.15, 0.15, N),
                                     rng.uniform(0.4, 1.4, N)]))
    phi = rng.normal(scale=0.08, size=(N, 3))
    q = jax.vmap(cr.quat_exp)(jnp.asarray(phi))
    v = jnp.asarray(rng.normal(scale=0.5, size=(N, 3)))
    w = jnp.asarray(rng.normal(scale=1.0, size=(N, 3)))
    tau = jnp.asarray(rng.uniform(-0.6, 0.0, (N, 6)))
    td = jnp.asarray(rng.normal(scale=20.0, size=(N, 6)))
    return p, cr.CableRobotState(c, q, v, w), tau, td


def _close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        scale = float(np.max(np.abs(np.asarray(y)))) or 1.0
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=SAME_MATHS_RTOL,
                                   atol=SAME_MATHS_RTOL * scale)


def test_step_equals_reference(batch):
    p, s, tau, _ = batch
    for sub in (1, 2, 6):  # unrolled and scanned substeps
        ps = dataclasses.replace(p, substeps=sub)
        f = jax.jit(jax.vmap(lambda s, t, ps=ps: cr.step(ps, s, t, 2e-3)))
        g = jax.jit(jax.vmap(lambda s, t, ps=ps: cr.step_reference(ps, s, t, 2e-3)))
        _close(f(s, tau), g(s, tau))


def test_terms_joints_and_accelerations_equal_reference(batch):
    p, s, tau, td = batch

    def new(s, tau, td):
        return (cr.terms(p, s.position, s.quat, td), cr.joints(p, s),
                cr.joint_accelerations(p, s, tau))

    def ref(s, tau, td):
        twist = jnp.concatenate([s.velocity, s.angular_velocity])
        xdd, K, kdx = cr.accelerations(p, s.position, s.quat, twist, tau)
        joints = (cr.inverse_kinematics(p, s.position, s.quat), K @ twist)
        return cr.terms_reference(p, s.position, s.quat, td), joints, K @ xdd + kdx

    _close(jax.jit(jax.vmap(new))(s, tau, td), jax.jit(jax.vmap(ref))(s, tau, td))


def test_forward_kinematics_recovers_pose(batch):
    p, s, _, _ = batch
    theta = jax.vmap(lambda c, q: cr.inverse_kinematics(p, c, q))(s.position, s.quat)
    fk = jax.jit(jax.vmap(lambda th, c, q: cr.forward_kinematics(p, th, c, q, 5)))
    guess_q = jax.vmap(cr.quat_normalize)(s.quat + 0.02)
    c, q, res = fk(theta, s.position + 0.02, guess_q)
    np.testing.assert_allclose(np.asarray(c), np.asarray(s.position), atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(np.asarray(q) * np.asarray(s.quat), 1)), 1.0,
                               atol=1e-12)
    assert float(jnp.max(res)) < 1e-10


def test_step_with_tensions_equals_the_step_and_the_tensions_apart(batch):
    """The tensions read from the step's first plant evaluation are the tensions at the
    start (the first stage evaluates the plant there, under the same torques), for both
    integrators and unrolled and scanned substeps; the step itself is unchanged."""
    p, s, tau, _ = batch
    for integrator in (cr.RK4, cr.SEMI_IMPLICIT_EULER):
        for sub in (1, 2, 6):
            ps = dataclasses.replace(p, substeps=sub, integrator=integrator)
            fused = jax.jit(jax.vmap(lambda s, t, ps=ps: cr.step_with_tensions(ps, s, t, 2e-3)))
            apart = jax.jit(jax.vmap(lambda s, t, ps=ps: (cr.step(ps, s, t, 2e-3),
                                                          cr.cable_tensions(ps, s, t))))
            _close(fused(s, tau), apart(s, tau))


def test_the_loop_takes_the_shared_tensions_and_the_pallas_plant_does_not():
    from jaxmpc.plants import registry
    from jaxmpc.plants.base import step_and_tensions

    assert registry.dynamics("cable_robot", "jax").step_with_tensions is cr.step_with_tensions
    # Its step is replaced, so the JAX pair must not run in its place.
    assert registry.dynamics("cable_robot", "pallas").step_with_tensions is None
    p = cr.default_params()
    s = cr.initial_state(p, jnp.zeros(3), jnp.array([1.0, 0.0, 0.0, 0.0]))
    tau = jnp.full(6, -0.3)
    plant = registry.dynamics("cable_robot", "jax")
    _close(step_and_tensions(plant, p, s, tau, 1e-3),
           step_and_tensions(plant._replace(step_with_tensions=None), p, s, tau, 1e-3))
