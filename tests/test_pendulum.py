"""The direct-drive pendulum: model terms, plant physics, convergence, gradients, vmap."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import pendulum

DT = 2e-3  # the paper's 500 Hz servo period [s]

# Small-oscillation period: the amplitude correction is theta0^2/16 = 6e-8 at
# theta0 = 1e-3 rad, RK4's phase error at h = 1 ms is ~1e-10, and linear
# interpolation of a zero crossing (where q'' = 0) is ~1e-9 of the period: 1e-6
# leaves margin while still catching a 1e-4 error in J or m g l_c.
PERIOD_RTOL = 1e-6
# Equilibrium: the net torque is cancelled to round-off (~1e-17 N m) and 100
# RK4 steps add at most ~1e-14 rad.
EQUILIBRIUM_ATOL = 1e-12
# Against the closed-form solution of J qdd = -V qd - F_c (tanh(qd/v_c) == 1 in
# float64 for qd > 0.2 rad/s): RK4 on a linear ODE at h = 1 ms is exact to ~1e-13.
COULOMB_ATOL = 1e-9
# Energy drift must shrink like h^4 (RK4): a drift ratio of 2^3.5 per halving
# of h allows for the pre-asymptotic regime (the observed ratio is ~20).
MIN_ORDER = 3.5
# Gradients: central differences with a relative step of 1e-4 have truncation
# error ~(1e-4)^2/6 ~ 2e-9 relative, and cancellation error eps |L| / (h |dL/dp|)
# below ~1e-7 even for the tiny viscous coefficient (1e-4 N m s, so h = 1e-8);
# 1e-6 relative is still tight enough to catch a wrong or missing term.
FD_RTOL = 1e-6
FD_REL_STEP = 1e-4
# vmap vs the per-item loop, substeps vs finer steps: the same float64
# arithmetic, possibly fused or reassociated differently by XLA: a few ulps.
SAME_ARITHMETIC_RTOL = 1e-13
# One float64 quantity computed two ways (formula vs library, AD vs closed form)
# through a handful of operations: a few ulps.
ROUNDOFF_RTOL = 1e-13


def _replace(p, **values):
    """dataclasses.replace with each value cast to the field's dtype: a weakly typed
    jnp.array(0.0) would change the jit cache key and recompile a plant rollout."""
    return dataclasses.replace(p, **{k: jnp.asarray(v, getattr(p, k).dtype)
                                     for k, v in values.items()})


def _frictionless(p):
    z = jnp.zeros_like(p.viscous_friction)
    return dataclasses.replace(p, viscous_friction=z, coulomb_friction=z)


def _rollout(p, s0, taus, dt=DT):
    """Open-loop rollout under a torque sequence (n, 1); returns (final, q trace)."""

    def body(s, tau):
        s = pendulum.step(p, s, tau, dt)
        return s, s.q[0]

    return jax.lax.scan(body, s0, taus)


_rollout_jit = jax.jit(_rollout)


def test_model_terms_shapes_and_values():
    p = pendulum.default_params()
    q, qd = jnp.array([0.7]), jnp.array([-2.0])
    M, h = pendulum.terms(p, q, qd)
    assert M.shape == (1, 1) and h.shape == (1,)
    J = p.inertia_pivot + p.rotor_inertia
    np.testing.assert_allclose(M, [[J]], rtol=ROUNDOFF_RTOL)
    np.testing.assert_allclose(h, p.viscous_friction * qd + p.mass * p.gravity * p.com_distance
                               * jnp.sin(q), rtol=ROUNDOFF_RTOL)
    np.testing.assert_array_equal(pendulum.mass_matrix(p, q), M)
    np.testing.assert_array_equal(pendulum.bias(p, q, qd), h)


def test_plant_is_model_plus_coulomb():
    """acceleration = M^-1 (tau - h_N) - F_c tanh(qd/v_c) / M: the only unmodelled term."""
    p = pendulum.default_params()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, qd, tau = (jnp.asarray(rng.normal(size=1)) for _ in range(3))
        M, h = pendulum.terms(p, q, qd)
        coul = p.coulomb_friction * jnp.tanh(qd / p.coulomb_velocity_scale)
        np.testing.assert_allclose(pendulum.acceleration(p, q, qd, tau),
                                   (tau - h - coul) / M[0, 0], rtol=ROUNDOFF_RTOL)


def test_small_oscillation_period():
    p = _frictionless(pendulum.default_params())
    J = float(p.inertia_pivot + p.rotor_inertia)
    expected = 2 * np.pi * np.sqrt(J / float(p.mass * p.gravity * p.com_distance))
    n = int(3.5 * expected / DT)  # three and a half periods
    final, q = _rollout_jit(p, pendulum.initial_state(p, q=1e-3), jnp.zeros((n, 1)))
    q = np.concatenate([[1e-3], np.asarray(q)])
    t = DT * np.arange(n + 1)
    # Downward zero crossings (q goes + to -), located by linear interpolation.
    k = np.nonzero((q[:-1] > 0) & (q[1:] <= 0))[0]
    crossings = t[k] + DT * q[k] / (q[k] - q[k + 1])
    assert len(crossings) >= 3
    periods = np.diff(crossings)
    np.testing.assert_allclose(periods, expected, rtol=PERIOD_RTOL)
    # Amplitude sqrt(q^2 + (qd/omega)^2) is conserved without friction (RK4's
    # damping at omega h = 6e-3 is ~(omega h)^6/144 per step, negligible).
    omega = 2 * np.pi / expected
    amplitude = np.hypot(float(final.q[0]), float(final.qd[0]) / omega)
    np.testing.assert_allclose(amplitude, 1e-3, rtol=PERIOD_RTOL)


@pytest.mark.parametrize("q0", [0.0, 0.5, -2.0])
def test_static_equilibrium(q0):
    """Holding torque tau = g(q0) (= h_N at rest) keeps the plant still, Coulomb on."""
    p = pendulum.default_params()
    s0 = pendulum.initial_state(p, q=q0)
    tau = pendulum.bias(p, s0.q, jnp.zeros(1))
    s, _ = _rollout_jit(p, s0, jnp.broadcast_to(tau, (100, 1)))
    np.testing.assert_allclose(s.q, s0.q, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.qd, 0.0, atol=EQUILIBRIUM_ATOL)


def test_coulomb_friction_decelerates_spinning_pendulum():
    p = _replace(pendulum.default_params(), gravity=0.0)
    viscous_only = _replace(p, coulomb_friction=0.0)
    qd0, n = 5.0, 500  # 1 s
    s0 = pendulum.initial_state(p, qd=qd0)
    taus = jnp.zeros((n, 1))
    with_coulomb, _ = _rollout_jit(p, s0, taus)
    without, _ = _rollout_jit(viscous_only, s0, taus)
    J, V, Fc = (float(x) for x in (p.inertia_pivot + p.rotor_inertia, p.viscous_friction,
                                   p.coulomb_friction))
    t = n * DT
    decay = np.exp(-V * t / J)
    np.testing.assert_allclose(without.qd[0], qd0 * decay, atol=COULOMB_ATOL)
    np.testing.assert_allclose(with_coulomb.qd[0], (qd0 + Fc / V) * decay - Fc / V,
                               atol=COULOMB_ATOL)
    # The Coulomb plant loses ~F_c t / J = 0.66 rad/s more than viscous alone.
    assert without.qd[0] - with_coulomb.qd[0] > 0.9 * Fc * t / J
    # ...and the controller's model does not know about it.
    M, h = pendulum.terms(p, s0.q, s0.qd)
    assert float(pendulum.acceleration(p, s0.q, s0.qd, jnp.zeros(1))[0]) < float(-h[0] / M[0, 0])


def test_coulomb_friction_is_smooth_through_zero_velocity():
    p = pendulum.default_params()
    q = jnp.zeros(1)
    f = lambda v: pendulum.acceleration(p, q, jnp.reshape(v, (1,)), jnp.zeros(1))[0]  # noqa: E731
    g = jax.grad(f)(0.0)
    # d/dqd of -(V qd + F_c tanh(qd / v_c)) / J at zero: finite and large.
    expected = -(p.viscous_friction + p.coulomb_friction / p.coulomb_velocity_scale) / (
        p.inertia_pivot + p.rotor_inertia)
    np.testing.assert_allclose(g, expected, rtol=ROUNDOFF_RTOL)


def test_energy_drift_converges_at_fourth_order():
    """Frictionless, unforced: energy is conserved by the ODE; RK4 drifts as h^4.

    A large swing (q0 = 2 rad, qd0 = 3 rad/s) and a coarse control period
    (50 ms, 20 steps = 1 s) keep the coarsest drift (~3e-5 J) far above
    round-off (~1e-16 J) even at the finest substep count.
    """
    p0 = _frictionless(pendulum.default_params())
    drifts = []
    for substeps in (1, 2, 4):
        p = dataclasses.replace(p0, substeps=substeps)
        s0 = pendulum.initial_state(p, q=2.0, qd=3.0)
        s, _ = _rollout_jit(p, s0, jnp.zeros((20, 1)), 0.05)
        drifts.append(abs(float(pendulum.energy(p, s) - pendulum.energy(p, s0))))
    drifts = np.array(drifts)
    assert drifts[-1] > 1e-12, drifts  # still above round-off
    orders = np.log2(drifts[:-1] / drifts[1:])
    assert np.all(orders >= MIN_ORDER), (drifts, orders)


def test_substeps_equal_finer_control_steps():
    """step with substeps=k over dt is k substeps=1 steps of dt/k (same arithmetic)."""
    p = pendulum.default_params()
    s0 = pendulum.initial_state(p, q=0.4, qd=-1.0)
    tau = jnp.array([0.05])
    a = jax.jit(pendulum.step)(dataclasses.replace(p, substeps=4), s0, tau, DT)
    p1 = dataclasses.replace(p, substeps=1)
    b = s0
    for _ in range(4):
        b = pendulum.step(p1, b, tau, DT / 4)
    np.testing.assert_allclose(a.q, b.q, rtol=SAME_ARITHMETIC_RTOL)
    np.testing.assert_allclose(a.qd, b.qd, rtol=SAME_ARITHMETIC_RTOL)


GRAD_FIELDS = ("mass", "com_distance", "inertia_pivot", "viscous_friction", "coulomb_friction",
               "gravity")


def test_parameter_gradients_match_finite_differences():
    p = pendulum.default_params()
    s0 = pendulum.initial_state(p, q=0.3, qd=1.0)
    taus = jnp.asarray(np.random.default_rng(1).normal(scale=0.1, size=(20, 1)))
    weights = jnp.linspace(0.5, 1.5, 20)

    def loss(values):
        pv = dataclasses.replace(p, **dict(zip(GRAD_FIELDS, values)))
        s, q = _rollout(pv, s0, taus)
        return jnp.sum(weights * q) + s.qd[0] ** 2

    values = tuple(getattr(p, f) for f in GRAD_FIELDS)
    loss_jit = jax.jit(loss)
    grads = jax.jit(jax.grad(loss))(values)
    for i, name in enumerate(GRAD_FIELDS):
        h = FD_REL_STEP * float(values[i])
        up = tuple(v + h if j == i else v for j, v in enumerate(values))
        dn = tuple(v - h if j == i else v for j, v in enumerate(values))
        fd = (float(loss_jit(up)) - float(loss_jit(dn))) / (2 * h)
        np.testing.assert_allclose(float(grads[i]), fd, rtol=FD_RTOL, err_msg=name)
        assert abs(fd) > 0, name  # each parameter matters to this loss


def test_state_gradient_finite():
    """Gradients w.r.t. the state exist and are finite at rest (tanh, not sign)."""
    p = pendulum.default_params()
    g = jax.grad(lambda q, qd: pendulum.step(p, pendulum.PendulumState(q, qd), jnp.zeros(1),
                                              DT).qd[0], argnums=(0, 1))(jnp.zeros(1), jnp.zeros(1))
    assert all(np.all(np.isfinite(x)) for x in g)


def test_vmap_over_params_and_states_equals_loop():
    p = pendulum.default_params()
    n = 8
    rng = np.random.default_rng(2)
    masses = jnp.asarray(rng.uniform(0.05, 0.2, n))
    # A full params pytree with a leading batch axis on every leaf (mass varied).
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), p)
    batch = dataclasses.replace(batch, mass=masses,
                                inertia_pivot=masses * p.com_distance**2 + 1e-3)
    states = pendulum.PendulumState(jnp.asarray(rng.normal(size=(n, 1))),
                                    jnp.asarray(rng.normal(size=(n, 1))))
    taus = jnp.asarray(rng.normal(scale=0.1, size=(n, 1)))
    out = jax.jit(jax.vmap(pendulum.step, in_axes=(0, 0, 0, None)))(batch, states, taus, DT)
    step = jax.jit(pendulum.step)
    for i in range(n):
        pi = jax.tree_util.tree_map(lambda x, i=i: x[i], batch)
        si = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        ref = step(pi, si, taus[i], DT)
        np.testing.assert_allclose(out.q[i], ref.q, rtol=SAME_ARITHMETIC_RTOL)
        np.testing.assert_allclose(out.qd[i], ref.qd, rtol=SAME_ARITHMETIC_RTOL)
    # Different masses really give different trajectories.
    assert len(np.unique(np.asarray(out.qd[:, 0]))) == n


def test_float32_params_stay_float32():
    p = jax.tree_util.tree_map(lambda x: x.astype(jnp.float32), pendulum.default_params())
    s = pendulum.initial_state(p, q=0.1)
    assert s.q.dtype == jnp.float32
    s = jax.jit(pendulum.step)(p, s, jnp.zeros(1, jnp.float32), jnp.float32(DT))
    assert s.q.dtype == jnp.float32 and s.qd.dtype == jnp.float32
    assert pendulum.energy(p, s).dtype == jnp.float32
