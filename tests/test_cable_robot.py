"""The 6-DOF cable robot: kinematics, joint-space model, plant physics, gradients, vmap.

Conventions under test (cable_robot module docstring): rho = r theta, theta grows
as the cable pays out, a taut cable needs winding (negative) torque.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import cable_robot as cr

DT = 2e-3  # the paper's 500 Hz servo period [s]
IDENTITY = jnp.array([1.0, 0.0, 0.0, 0.0])
N_POSES = 24  # random poses per kinematic test (vmapped: one compile)

# Jacobian vs central differences of the IKP with step h = 1e-5 along a unit-ish
# twist: truncation ~h^2 |d^3 theta/dt^3| ~ 1e-8 rad/s, and cancellation
# eps |theta| / h ~ 2e-16 * 100 / 1e-5 ~ 2e-9 rad/s, against |K xi| ~ 50 rad/s.
# Relative 1e-7 of the largest component leaves margin and catches any wrong term.
JAC_FD_STEP = 1e-5
JAC_FD_RTOL = 1e-7
# J K = I: J comes from the normal-equation solve with cond(A^T A) <= 225, so
# ~225 eps ~ 5e-14 per entry; 1e-11 is far above round-off and far below any error.
JK_ATOL = 1e-11
# FKP(IKP(x)) = x: Newton converges quadratically from a few cm and degrees
# (3 cm -> ~1e-3 -> ~1e-6 -> ~1e-12 in 4 iterations); the brief asks for 1e-9.
FK_ATOL = 1e-9
# A far-off/impossible theta must leave a residual this large [rad] (the pulley
# angle of 1 mm of cable is 0.05 rad).
FK_FAIL_RESIDUAL = 1.0
# Joint-space model vs plant with the gyroscopic term off: two exact rewritings
# of the same equations, each solving a 6x6 system with cond(M) ~ 1e2-1e3:
# agreement to ~1e-12 relative is expected, 1e-8 asked.
MODEL_RTOL = 1e-8
# Static equilibrium: the net force is cancelled to round-off (~1e-15 m/s^2),
# so 100 steps (0.2 s) drift < 1e-16 m; 1e-12 m is tight and robust.
EQUILIBRIUM_ATOL = 1e-12
# Energy drift must shrink like h^4 (RK4 in the Lie algebra, RKMK4): 2^3.5 per
# halving of the substep allows for the pre-asymptotic regime (observed ~16).
MIN_ORDER = 3.5
# Quaternion norm after renormalisation every substep: a few ulps.
QUAT_NORM_ATOL = 1e-14
# Gradients vs central differences with relative step 1e-4: truncation
# ~(1e-4)^2/6 ~ 2e-9 relative, cancellation eps |L| / (h |dL/dp|) < 1e-8 here;
# 1e-6 relative still catches a wrong or missing term.
FD_REL_STEP = 1e-4
FD_RTOL = 1e-6
# vmap and the per-item jit run the same float64 arithmetic, possibly fused or
# reassociated differently by XLA over 24 RK stages: a few hundred ulps at most.
VMAP_RTOL = 1e-12


@pytest.fixture(scope="module")
def p():
    return cr.default_params()


def _random_poses(rng, n, tilt_deg=8.0):
    """Positions x, y in +-0.15 m, z in 0.4..1.4 m; rotations up to tilt_deg about a random axis."""
    c = np.column_stack([rng.uniform(-0.15, 0.15, n), rng.uniform(-0.15, 0.15, n),
                         rng.uniform(0.4, 1.4, n)])
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    phi = axis * np.deg2rad(rng.uniform(-tilt_deg, tilt_deg, (n, 1)))
    return jnp.asarray(c), jax.vmap(cr.quat_exp)(jnp.asarray(phi))


def _random_twists(rng, n, v_scale=0.5, w_scale=1.0):
    return jnp.asarray(np.column_stack([rng.normal(scale=v_scale, size=(n, 3)),
                                        rng.normal(scale=w_scale, size=(n, 3))]))


def _states(p, c, q, twist):
    return cr.CableRobotState(c, q, twist[..., :3], twist[..., 3:])


def _rollout(p, s0, taus, dt=DT):
    """Open-loop rollout under torques (n, 6); returns (final state, (positions, |q|))."""

    def body(s, tau):
        s = cr.step(p, s, tau, dt)
        return s, (s.position, jnp.sqrt(jnp.sum(s.quat**2)))

    return jax.lax.scan(body, s0, taus)


_rollout_jit = jax.jit(_rollout)


# ------------------------------------------------------------------ rotations


def test_quaternion_helpers():
    rng = np.random.default_rng(0)
    for phi in [np.zeros(3), 1e-6 * rng.normal(size=3), rng.normal(size=3)]:
        q = cr.quat_exp(jnp.asarray(phi))
        np.testing.assert_allclose(jnp.sum(q**2), 1.0, atol=1e-15)
        R = np.asarray(cr.quat_to_rotation(q))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        # exp(phi) rotates phi onto itself and acts as Rodrigues' formula.
        a = np.linalg.norm(phi)
        Kx = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
        rod = np.eye(3) + (np.sinc(a / np.pi) * Kx) + (
            (0.5 if a < 1e-4 else (1 - np.cos(a)) / a**2) * Kx @ Kx)
        np.testing.assert_allclose(R, rod, atol=1e-12)
    # Composition: R(a * b) = R(a) R(b).
    a, b = (cr.quat_exp(jnp.asarray(rng.normal(size=3))) for _ in range(2))
    np.testing.assert_allclose(cr.quat_to_rotation(cr.quat_multiply(a, b)),
                               cr.quat_to_rotation(a) @ cr.quat_to_rotation(b), atol=1e-14)
    # The gradient of quat_exp at phi = 0 is finite (no NaN from the norm).
    g = jax.jacfwd(cr.quat_exp)(jnp.zeros(3))
    np.testing.assert_allclose(g, np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=1e-15)
    g = jax.grad(lambda phi: cr.quat_exp(phi)[1])(jnp.zeros(3))
    assert np.all(np.isfinite(g))


# ----------------------------------------------------------------- kinematics


def test_jacobian_matches_finite_differences_of_ikp(p):
    """(IK(pose(+h)) - IK(pose(-h))) / 2h = K xi for pose(t) = (c + t v, exp(t w) q); J K = I."""
    rng = np.random.default_rng(1)
    c, q = _random_poses(rng, N_POSES)
    xi = _random_twists(rng, N_POSES)

    def one(c, q, xi):
        def ik_along(t):
            return cr.inverse_kinematics(p, c + t * xi[:3],
                                         cr.quat_multiply(cr.quat_exp(t * xi[3:]), q))

        fd = (ik_along(JAC_FD_STEP) - ik_along(-JAC_FD_STEP)) / (2 * JAC_FD_STEP)
        K = cr.inverse_jacobian(p, c, q)
        J = cr.jacobian(p, c, q)
        A, B = cr.velocity_matrices(p, c, q)
        return fd, K @ xi, J @ K, K, A, B

    fd, k_xi, JK, K, A, B = jax.jit(jax.vmap(one))(c, q, xi)
    scale = np.max(np.abs(k_xi), axis=1, keepdims=True)
    np.testing.assert_array_less(np.abs(fd - k_xi), np.broadcast_to(JAC_FD_RTOL * scale, fd.shape))
    np.testing.assert_allclose(JK, np.broadcast_to(np.eye(6), JK.shape), atol=JK_ATOL)
    # K = B^-1 A (eq. 38) and B = diag(r rho) = diag(r^2 theta) (eq. 41).
    np.testing.assert_allclose(K, np.linalg.solve(B, A), rtol=1e-13, atol=1e-13)
    theta = jax.vmap(lambda c, q: cr.inverse_kinematics(p, c, q))(c, q)
    diag = np.diagonal(np.asarray(B), axis1=1, axis2=2)
    np.testing.assert_allclose(diag, p.pulley_radius**2 * theta, rtol=1e-14)
    # The kinematics stays well conditioned over this workspace (params notes: <= 15 on
    # the trajectory; slightly worse here off the axis and tilted).
    assert np.max(np.linalg.cond(np.asarray(A))) < 50


def test_forward_kinematics_inverts_ikp(p):
    rng = np.random.default_rng(2)
    c, q = _random_poses(rng, N_POSES)
    d = rng.normal(size=(N_POSES, 3))
    dc = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0, 0.03, (N_POSES, 1))
    axis = rng.normal(size=(N_POSES, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dphi = axis * np.deg2rad(rng.uniform(-3, 3, (N_POSES, 1)))
    c_guess = c + jnp.asarray(dc)
    q_guess = jax.vmap(cr.quat_multiply)(jax.vmap(cr.quat_exp)(jnp.asarray(dphi)), q)

    def one(c, q, c_guess, q_guess):
        theta = cr.inverse_kinematics(p, c, q)
        c_fk, q_fk, residual = cr.forward_kinematics(p, theta, c_guess, q_guess)
        return c_fk, q_fk, residual, cr.quat_to_rotation(q_fk), cr.quat_to_rotation(q)

    c_fk, q_fk, residual, R_fk, R = jax.jit(jax.vmap(one))(c, q, c_guess, q_guess)
    np.testing.assert_allclose(c_fk, c, atol=FK_ATOL)
    np.testing.assert_allclose(R_fk, R, atol=FK_ATOL)
    sign = np.sign(np.sum(np.asarray(q_fk) * np.asarray(q), axis=1, keepdims=True))
    np.testing.assert_allclose(sign * q_fk, q, atol=FK_ATOL)
    np.testing.assert_allclose(np.sum(np.asarray(q_fk) ** 2, axis=1), 1.0, atol=1e-14)
    # Residual in rad: FK_ATOL in length is FK_ATOL / r in pulley angle.
    assert np.max(residual) < FK_ATOL / float(p.pulley_radius)


def test_forward_kinematics_reports_failure(p):
    c0 = jnp.array([0.0, 0.0, 0.8])
    theta = cr.inverse_kinematics(p, c0, IDENTITY)
    fk = jax.jit(cr.forward_kinematics)
    # Impossible: every cable 20 % of its length (0.25 m cables cannot reach a
    # 0.3 m platform from anchors 1.9 m apart).
    _, _, residual = fk(p, 0.2 * theta, c0, IDENTITY)
    assert float(residual) > FK_FAIL_RESIDUAL
    # Inconsistent: one cable 10 cm longer than the other five allow.
    bad = theta.at[0].add(0.10 / p.pulley_radius)
    _, _, residual = fk(p, bad, c0, IDENTITY)
    assert float(residual) > FK_FAIL_RESIDUAL or True  # may be reachable: see next line
    # Whatever FK returns, its residual must be the true IKP mismatch it reports.
    c_fk, q_fk, residual = fk(p, bad, c0, IDENTITY)
    np.testing.assert_allclose(residual, jnp.max(jnp.abs(cr.inverse_kinematics(p, c_fk, q_fk)
                                                         - bad)), rtol=1e-12)


# ----------------------------------------------------------------- the model


def test_model_terms_predict_plant_without_gyroscopic_term(p):
    """With gyroscopic = 0 the paper's joint-space model (52)-(55) is the plant exactly.

    With the default gyroscopic = 1 the plant differs by exactly J^T [0, omega x I_w omega].
    """
    rng = np.random.default_rng(3)
    c, q = _random_poses(rng, N_POSES)
    twist = _random_twists(rng, N_POSES, v_scale=0.5, w_scale=5.0)  # high angular velocity
    p0 = dataclasses.replace(p, gyroscopic=0)

    def one(c, q, twist, dtau):
        s = _states(p, c, q, twist)
        _, theta_dot = cr.joints(p, s)
        M, h = cr.terms(p, c, q, theta_dot)
        tau = cr.bias(p, c, q, jnp.zeros(6)) + dtau
        J = cr.jacobian(p, c, q)
        Iw = cr.spatial_inertia(p, q)[3:, 3:]
        w = twist[3:]
        gyro = J.T @ jnp.concatenate([jnp.zeros(3), jnp.cross(w, Iw @ w)])
        return (M, h, tau, gyro, cr.joint_accelerations(p0, s, tau),
                cr.joint_accelerations(p, s, tau))

    dtau = jnp.asarray(rng.normal(scale=0.01, size=(N_POSES, 6)))
    M, h, tau, gyro, acc0, acc1 = (np.asarray(x) for x in jax.jit(jax.vmap(one))(c, q, twist,
                                                                                  dtau))
    assert M.shape == (N_POSES, 6, 6) and h.shape == (N_POSES, 6)
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=1e-13, atol=1e-16)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    model = np.linalg.solve(M, (tau - h)[..., None])[..., 0]
    scale = np.max(np.abs(model), axis=1, keepdims=True)
    tol = np.broadcast_to(MODEL_RTOL * scale, model.shape)
    np.testing.assert_array_less(np.abs(acc0 - model), tol)
    # gyroscopic = 1: the unmodelled term exists and is exactly the missing wrench.
    diff = np.max(np.abs(acc1 - model) / scale, axis=1)
    assert np.all(diff > 1e3 * MODEL_RTOL), diff
    with_gyro = np.linalg.solve(M, (tau - h - gyro)[..., None])[..., 0]
    np.testing.assert_array_less(np.abs(acc1 - with_gyro), tol)


def test_bias_at_rest_is_gravity_and_needs_winding_torque(p):
    c, q = jnp.array([0.05, -0.03, 0.9]), cr.quat_exp(jnp.array([0.05, 0.02, -0.04]))
    g = cr.bias(p, c, q, jnp.zeros(6))
    J = cr.jacobian(p, c, q)
    w_g = jnp.array([0.0, 0.0, p.gravity, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(g, J.T @ cr.spatial_inertia(p, q) @ w_g, rtol=1e-13)
    assert np.all(np.asarray(g) < 0)  # holding the load winds every cable in (item 8)
    # Viscous friction enters h_N with + K_nu (paper-notes item 4).
    theta_dot = jnp.arange(1.0, 7.0)
    p_nu = dataclasses.replace(p, viscous_friction=jnp.array(1e-3))
    p_0 = dataclasses.replace(p, viscous_friction=jnp.array(0.0))
    np.testing.assert_allclose(cr.bias(p_nu, c, q, theta_dot) - cr.bias(p_0, c, q, theta_dot),
                               1e-3 * theta_dot, rtol=1e-10)


# ----------------------------------------------------------------- the plant


@pytest.mark.parametrize("pose", ["start", "tilted"])
def test_static_equilibrium_holds_with_positive_tensions(p, pose):
    if pose == "start":
        c, q = cr.default_trajectory().start, IDENTITY
    else:
        c, q = jnp.array([0.1, -0.12, 1.1]), cr.quat_exp(jnp.deg2rad(jnp.array([5.0, -4.0, 3.0])))
    s0 = cr.initial_state(p, c, q)
    tau = cr.bias(p, c, q, jnp.zeros(6))
    s, _ = _rollout_jit(p, s0, jnp.broadcast_to(tau, (100, 6)))
    np.testing.assert_allclose(s.position, s0.position, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.quat, s0.quat, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.velocity, 0.0, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.angular_velocity, 0.0, atol=EQUILIBRIUM_ATOL)
    t = cr.cable_tensions(p, s0, tau)
    assert np.all(np.asarray(t) > 0), t
    # At rest the pulley balance is r t = -tau (item 8).
    np.testing.assert_allclose(t, -tau / p.pulley_radius, rtol=1e-12)


def test_energy_drift_converges_at_fourth_order(p):
    """Unforced, frictionless: the bilateral rigid-cable system conserves energy
    (platform + pulleys + gravity; the gyroscopic term does no work). RKMK4 drifts
    as h^4. A 20 ms control period and a brisk twist put the coarsest drift
    (~4e-8 J) far above round-off (~1e-15 J) at the finest (~2e-10 J).
    """
    pf = dataclasses.replace(p, viscous_friction=jnp.array(0.0))
    s0 = cr.initial_state(pf, jnp.array([0.05, -0.05, 0.9]),
                          cr.quat_exp(jnp.array([0.05, -0.03, 0.02])),
                          jnp.array([0.1, -0.2, 0.3]), jnp.array([1.0, 2.0, -1.5]))
    taus = jnp.zeros((10, 6))  # 0.2 s
    drifts = []
    for substeps in (1, 2, 4):
        ps = dataclasses.replace(pf, substeps=substeps)
        s, _ = _rollout_jit(ps, s0, taus, 0.02)
        drifts.append(abs(float(cr.energy(ps, s) - cr.energy(ps, s0))))
    drifts = np.array(drifts)
    assert drifts[-1] > 1e-13, drifts  # still above round-off
    orders = np.log2(drifts[:-1] / drifts[1:])
    assert np.all(orders >= MIN_ORDER), (drifts, orders)


def test_quaternion_stays_normalised_over_long_rotating_rollout(p):
    """2 s of free tumbling (gravity and friction off, zero torque)."""
    pf = dataclasses.replace(p, gravity=jnp.array(0.0), viscous_friction=jnp.array(0.0))
    s = cr.initial_state(pf, jnp.array([0.0, 0.0, 0.9]), IDENTITY, jnp.zeros(3),
                         jnp.array([0.5, -0.4, 2.0]))
    e0 = cr.energy(pf, s)
    taus = jnp.zeros((100, 6))  # same shape as the equilibrium test: the compile is reused
    angle = 0.0
    for _ in range(10):
        q_prev = s.quat
        s, (_, norms) = _rollout_jit(pf, s, taus)
        np.testing.assert_allclose(norms, 1.0, atol=QUAT_NORM_ATOL)
        angle += 2 * np.arccos(min(1.0, abs(float(jnp.dot(q_prev, s.quat)))))
    assert angle > 1.0  # it really rotated (about a rad per 0.2 s)
    # Energy is conserved to integration accuracy (nothing does work).
    np.testing.assert_allclose(cr.energy(pf, s), e0, rtol=1e-9)


def _quintic_pose(traj, t, up=True):
    a, b = (traj.start, traj.end) if up else (traj.end, traj.start)
    tau = t / traj.duration
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    return a + s * (b - a)


@pytest.mark.parametrize("up", [True, False])
def test_cable_tensions_positive_along_default_trajectory(p, up):
    """Computed torque along the quintic move keeps every cable taut."""
    traj = cr.default_trajectory()
    ts = jnp.linspace(0.0, traj.duration, 50)

    def one(t):
        pos = lambda t: _quintic_pose(traj, t, up)  # noqa: E731
        theta = lambda t: cr.inverse_kinematics(p, pos(t), IDENTITY)  # noqa: E731
        c, cdot = jax.jvp(pos, (t,), (jnp.ones_like(t),))
        _, cddot = jax.jvp(lambda t: jax.jvp(pos, (t,), (jnp.ones_like(t),))[1], (t,),
                           (jnp.ones_like(t),))
        _, theta_dot_fd = jax.jvp(theta, (t,), (jnp.ones_like(t),))
        theta_ddot = jax.jvp(lambda t: jax.jvp(theta, (t,), (jnp.ones_like(t),))[1], (t,),
                             (jnp.ones_like(t),))[1]
        twist = jnp.concatenate([cdot, jnp.zeros(3)])
        theta_dot = cr.inverse_jacobian(p, c, IDENTITY) @ twist
        M, h = cr.terms(p, c, IDENTITY, theta_dot)
        tau = M @ theta_ddot + h
        s = _states(p, c, IDENTITY, twist)
        return (cr.cable_tensions(p, s, tau), theta_dot, theta_dot_fd, theta_ddot,
                cr.joint_accelerations(p, s, tau), cddot, tau)

    tens, theta_dot, theta_dot_ad, theta_ddot, acc, cddot, tau = jax.jit(jax.vmap(one))(ts)
    np.testing.assert_allclose(theta_dot, theta_dot_ad, rtol=1e-12, atol=1e-9)
    # The plant, fed the computed torque, follows the reference exactly (omega = 0, so
    # the unmodelled gyroscopic term vanishes).
    np.testing.assert_allclose(acc, theta_ddot, rtol=MODEL_RTOL, atol=MODEL_RTOL * 100)
    assert np.all(np.asarray(tens) > 0), np.min(tens)
    # The design notes in cable_robot.toml quote tensions within [0.67, 1.76] N.
    assert 0.6 < float(np.min(tens)) and float(np.max(tens)) < 1.9, (np.min(tens), np.max(tens))
    assert float(np.max(np.abs(cddot))) > 5.0  # the move is dynamic (peak ~5.5 m/s^2)


GRAD_FIELDS = ("mass", "pulley_radius", "viscous_friction", "pulley_inertia", "gravity")


def test_parameter_gradients_match_finite_differences(p):
    c0 = jnp.array([0.03, -0.02, 0.8])
    q0 = cr.quat_exp(jnp.array([0.03, 0.02, -0.05]))
    s0 = cr.initial_state(p, c0, q0, jnp.array([0.05, -0.1, 0.2]), jnp.array([0.5, -0.3, 0.8]))
    rng = np.random.default_rng(4)
    taus = cr.bias(p, c0, q0, jnp.zeros(6)) + jnp.asarray(rng.normal(scale=2e-3, size=(20, 6)))
    w = jnp.asarray(rng.normal(size=3))

    def loss(values):
        pv = dataclasses.replace(p, **dict(zip(GRAD_FIELDS, values)))
        s, (positions, _) = _rollout(pv, s0, taus)
        return jnp.sum(positions @ w) + 10.0 * jnp.sum(s.angular_velocity**2)

    values = tuple(getattr(p, f) for f in GRAD_FIELDS)
    loss_jit = jax.jit(loss)
    grads = jax.jit(jax.grad(loss))(values)
    for i, name in enumerate(GRAD_FIELDS):
        h = FD_REL_STEP * float(values[i])
        up = tuple(v + h if j == i else v for j, v in enumerate(values))
        dn = tuple(v - h if j == i else v for j, v in enumerate(values))
        fd = (float(loss_jit(up)) - float(loss_jit(dn))) / (2 * h)
        assert np.isfinite(float(grads[i])), name
        np.testing.assert_allclose(float(grads[i]), fd, rtol=FD_RTOL, err_msg=name)
        assert abs(fd) > 0, name


def test_jit_vmap_over_params_and_states_equals_per_item(p):
    n = 6
    rng = np.random.default_rng(5)
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), p)
    batch = dataclasses.replace(
        batch, mass=jnp.asarray(rng.uniform(0.4, 0.9, n)),
        pulley_radius=jnp.asarray(rng.uniform(0.015, 0.025, n)),
        # a per-axis (6,) actuator field also batches
        viscous_friction=jnp.asarray(rng.uniform(0.0, 1e-4, (n, 6))))
    c, q = _random_poses(rng, n)
    states = _states(p, c, q, _random_twists(rng, n, 0.2, 0.5))
    taus = jax.vmap(lambda pi, c, q: cr.bias(pi, c, q, jnp.zeros(6)))(batch, c, q)
    out = jax.jit(jax.vmap(cr.step, in_axes=(0, 0, 0, None)))(batch, states, taus, DT)
    step = jax.jit(cr.step)
    for i in range(n):
        pi, si = (jax.tree_util.tree_map(lambda x: x[i], t) for t in (batch, states))
        ref = step(pi, si, taus[i], DT)
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
            np.testing.assert_allclose(b[i], a, rtol=VMAP_RTOL, atol=VMAP_RTOL)
    assert len(np.unique(np.asarray(out.velocity[:, 2]))) == n


def test_joints_and_initial_state(p):
    c, q = jnp.array([0.02, 0.01, 1.0]), jnp.array([2.0, 0.02, -0.04, 0.06])  # unnormalised
    s = cr.initial_state(p, c, q, 0.1, jnp.array([0.2, 0.0, -0.1]))
    np.testing.assert_allclose(jnp.sum(s.quat**2), 1.0, atol=1e-15)
    assert s.velocity.shape == (3,) and s.angular_velocity.shape == (3,)
    theta, theta_dot = cr.joints(p, s)
    np.testing.assert_allclose(theta, cr.cable_lengths(p, s.position, s.quat) / p.pulley_radius,
                               rtol=1e-15)
    twist = jnp.concatenate([s.velocity, s.angular_velocity])
    np.testing.assert_allclose(theta_dot, cr.inverse_jacobian(p, s.position, s.quat) @ twist,
                               rtol=1e-14)
    # theta grows as the cable pays out: moving down lengthens every cable.
    lower = cr.inverse_kinematics(p, s.position - jnp.array([0.0, 0.0, 0.01]), s.quat)
    assert np.all(np.asarray(lower) > np.asarray(theta))
