"""The 6-DOF cable robot: kinematics, joint-space model, plant physics, gradients, vmap.

Conventions under test (cable_robot module docstring): rho = r theta, theta grows
as the cable pays out, a taut cable needs winding (negative) torque.

Compile budget. Compiling anything that contains a robot step or the unrolled 6x6
algebra costs seconds on the CI CPU, far more than running it. So the tests share
a few jitted functions with fixed shapes: `_rollout_jit` (every forward rollout,
N_ROLLOUT steps with per-step periods) and `_evaluate` (every pointwise model and
plant quantity, padded to N_EVAL states). Parameter values are pytree leaves and
never trigger a recompile; only the static fields and shapes do.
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
N_POSES = 32  # random poses per kinematic test
N_EVAL = 100  # batch of every `_evaluate` call (padded)
N_ROLLOUT = 100  # control steps of every forward rollout

# Jacobian vs central differences of the IKP with step h = 1e-5 along a twist of
# order 1: truncation ~h^2 |d^3 theta/dt^3| ~ 1e-8 rad/s and cancellation
# eps |theta| / h ~ 2e-16 * 100 / 1e-5 ~ 2e-9 rad/s, against |K xi| ~ 50 rad/s.
# 1e-7 of the largest component leaves margin and still catches any wrong term.
JAC_FD_STEP = 1e-5
JAC_FD_RTOL = 1e-7
# J K = I: J comes from the normal-equation solve with cond(A^T A) <= ~1e3 here, so
# ~1e3 eps ~ 2e-13 per entry; 1e-11 is far above round-off and far below any error.
JK_ATOL = 1e-11
# FKP(IKP(x)) = x: Newton converges quadratically from a few cm and degrees
# (3 cm -> ~1e-3 -> ~1e-6 -> ~1e-12 in 4 iterations); the brief asks for 1e-9.
FK_ATOL = 1e-9
# An impossible theta must leave a residual this large [rad] (the pulley angle of
# 1 mm of cable is 0.05 rad).
FK_FAIL_RESIDUAL = 1.0
# Joint-space model vs plant with the gyroscopic term off: two exact rewritings of
# the same equations, each solving a 6x6 system with cond(M) ~ 1e2-1e3; ~1e-12
# relative is expected, 1e-8 asked.
MODEL_RTOL = 1e-8
# Static equilibrium: the net force is cancelled to round-off (~1e-15 m/s^2), so
# 100 steps (0.2 s) drift < 1e-16 m; 1e-12 is tight and robust.
EQUILIBRIUM_ATOL = 1e-12
# Energy drift must shrink like h^4 (RK4 in the Lie algebra, RKMK4): 2^3.5 per
# halving of the substep allows for the pre-asymptotic regime (observed ~2^4.3).
MIN_ORDER = 3.5
# Quaternion norm after renormalisation every substep: a few ulps.
QUAT_NORM_ATOL = 1e-14
# Gradients vs central differences with relative step 1e-4: truncation
# ~(1e-4)^2/6 ~ 2e-9 relative, cancellation eps |L| / (h |dL/dp|) < 1e-8 here;
# 1e-6 relative still catches a wrong or missing term.
FD_REL_STEP = 1e-4
FD_RTOL = 1e-6
# vmap vs per-item, substeps vs finer steps: the same float64 arithmetic, possibly
# fused or reassociated differently by XLA: a few hundred ulps at most.
SAME_ARITHMETIC_RTOL = 1e-12
# One float64 quantity computed two ways (closed form vs library, AD vs formula)
# through O(10-100) operations: a few hundred ulps of the largest term at most.
ROUNDOFF_TOL = 1e-13
# Free tumbling for 2 s at |omega| ~ 2 rad/s with 1 ms RKMK4 substeps: the energy
# drifts by ~(omega h)^4 ~ 1e-11 relative; 1e-9 leaves margin.
TUMBLE_ENERGY_RTOL = 1e-9

# XLA:CPU's LLVM optimisation level 0 halves the compile time of these graphs
# (8 -> 4 CPU-s for `_evaluate`, 21 -> 15 for the gradient) and leaves the
# arithmetic alone (no fast-math either way); the tests run each graph briefly.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def _jit(f, **kwargs):
    return jax.jit(f, compiler_options=FAST_COMPILE, **kwargs)


# -------------------------------------------------------------------- helpers


def _replace(p, **values):
    """dataclasses.replace with each value cast to the field's dtype: a weakly typed
    jnp.array(0.0) would change the jit cache key and recompile a rollout."""
    return dataclasses.replace(p, **{k: jnp.asarray(v, getattr(p, k).dtype)
                                     for k, v in values.items()})


@pytest.fixture(scope="module")
def p():
    return cr.default_params()


def _np_quat(phi):
    """Unit quaternions (n, 4) [w, x, y, z] of rotation vectors phi (n, 3), in numpy."""
    phi = np.atleast_2d(phi)
    a = np.linalg.norm(phi, axis=1, keepdims=True)
    axis = phi / np.where(a > 0, a, 1.0)
    return np.concatenate([np.cos(a / 2), np.sin(a / 2) * axis], axis=1)


def _np_quat_multiply(a, b):
    """Hamilton products of (n, 4) quaternion arrays, in numpy."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw],
                    axis=1)


def _random_poses(rng, n, tilt_deg=8.0):
    """x, y in +-0.15 m, z in 0.4..1.4 m; rotations up to tilt_deg about a random axis."""
    c = np.column_stack([rng.uniform(-0.15, 0.15, n), rng.uniform(-0.15, 0.15, n),
                         rng.uniform(0.4, 1.4, n)])
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.deg2rad(rng.uniform(-tilt_deg, tilt_deg, (n, 1)))
    return jnp.asarray(c), jnp.asarray(_np_quat(axis * angle))


def _random_twists(rng, n, v_scale=0.5, w_scale=1.0):
    return jnp.asarray(np.column_stack([rng.normal(scale=v_scale, size=(n, 3)),
                                        rng.normal(scale=w_scale, size=(n, 3))]))


def _states(c, q, twist):
    return cr.CableRobotState(c, q, twist[..., :3], twist[..., 3:])


def _twist(s):
    return jnp.concatenate([s.velocity, s.angular_velocity], axis=-1)


def _dts(n_active, dt=DT, n=N_ROLLOUT):
    """Per-step periods: n_active steps of dt, then steps of period 0 (the identity)."""
    return jnp.zeros(n).at[:n_active].set(dt)


def _rollout(p, s0, taus, dts):
    """Open-loop rollout under torques (n, 6) with per-step periods dts (n,) [s];
    returns (final state, (positions (n, 3), |q| (n,)))."""

    def body(s, inputs):
        tau, dt = inputs
        s = cr.step(p, s, tau, dt)
        return s, (s.position, jnp.sqrt(jnp.sum(s.quat**2)))

    return jax.lax.scan(body, s0, (taus, dts))


_rollout_jit = _jit(_rollout)


@_jit
def _evaluate_jit(p, c, q, twist, tau):
    def one(c, q, twist, tau):
        s = _states(c, q, twist)
        theta, theta_dot = cr.joints(p, s)
        M, h = cr.terms(p, c, q, theta_dot)
        A, B = cr.velocity_matrices(p, c, q)
        J = cr.jacobian(p, c, q)
        Me = cr.spatial_inertia(p, q)
        w = twist[3:]
        return dict(
            theta=theta, theta_dot=theta_dot, K=cr.inverse_jacobian(p, c, q), J=J, A=A, B=B,
            M=M, h=h, h_rest=cr.bias(p, c, q, jnp.zeros(6)), Me=Me,
            # the wrench the paper's model omits, mapped to the joints: J^T [0, w x I_w w]
            gyro=J.T @ jnp.concatenate([jnp.zeros(3), jnp.cross(w, Me[3:, 3:] @ w)]),
            acc=cr.joint_accelerations(p, s, tau),
            acc_no_gyro=cr.joint_accelerations(dataclasses.replace(p, gyroscopic=0), s, tau),
            tensions=cr.cable_tensions(p, s, tau), energy=cr.energy(p, s))

    return jax.vmap(one)(c, q, twist, tau)


def _evaluate(p, c, q, twist=None, tau=None):
    """Model and plant quantities at up to N_EVAL states, as numpy arrays.

    c (n, 3) or (3,), q (n, 4), twist (n, 6) [m/s, rad/s] (default 0), tau (n, 6)
    [N m] (default 0); padded to N_EVAL so that every call shares one compile.
    """
    c, q = jnp.atleast_2d(c), jnp.atleast_2d(q)
    n = c.shape[0]
    twist = jnp.zeros((n, 6)) if twist is None else jnp.atleast_2d(twist)
    tau = jnp.zeros((n, 6)) if tau is None else jnp.atleast_2d(tau)
    assert n <= N_EVAL

    def pad(x):
        return jnp.concatenate([x, jnp.broadcast_to(x[:1], (N_EVAL - n,) + x.shape[1:])])

    out = _evaluate_jit(p, pad(c), pad(q), pad(twist), pad(tau))
    return {k: np.asarray(v[:n]) for k, v in out.items()}


# ------------------------------------------------------------------ rotations


def test_quaternion_helpers():
    @jax.jit
    def rot(phi):
        q = cr.quat_exp(phi)
        return q, cr.quat_to_rotation(q), jax.jacfwd(cr.quat_exp)(phi)

    rng = np.random.default_rng(0)
    for phi in [np.zeros(3), 1e-6 * rng.normal(size=3), rng.normal(size=3)]:
        q, R, dq = (np.asarray(x) for x in rot(jnp.asarray(phi)))
        np.testing.assert_allclose(np.sum(q**2), 1.0, atol=ROUNDOFF_TOL)
        np.testing.assert_allclose(q, _np_quat(phi)[0], atol=ROUNDOFF_TOL)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=ROUNDOFF_TOL)
        # Rodrigues' formula for the rotation by |phi| about phi.
        a = np.linalg.norm(phi)
        Kx = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
        rod = np.eye(3) + np.sinc(a / np.pi) * Kx + (
            (0.5 if a < 1e-4 else (1 - np.cos(a)) / a**2) * Kx @ Kx)
        np.testing.assert_allclose(R, rod, atol=ROUNDOFF_TOL)
        # The derivative is finite everywhere, including phi = 0 (no NaN from the norm).
        assert np.all(np.isfinite(dq))
        if a == 0:
            np.testing.assert_allclose(dq, np.vstack([np.zeros(3), 0.5 * np.eye(3)]),
                                       atol=ROUNDOFF_TOL)
    # Composition: R(a * b) = R(a) R(b).
    qa, Ra, _ = rot(jnp.asarray(rng.normal(size=3)))
    qb, Rb, _ = rot(jnp.asarray(rng.normal(size=3)))
    np.testing.assert_allclose(_np_quat_multiply(np.asarray(qa)[None], np.asarray(qb)[None])[0],
                               cr.quat_multiply(qa, qb), atol=ROUNDOFF_TOL)
    np.testing.assert_allclose(cr.quat_to_rotation(cr.quat_multiply(qa, qb)), Ra @ Rb,
                               atol=ROUNDOFF_TOL)


# ----------------------------------------------------------------- kinematics


def test_jacobian_matches_finite_differences_of_ikp(p):
    """(IK(pose(+h)) - IK(pose(-h))) / 2h = K xi for pose(t) = (c + t v, exp(t w) q); J K = I."""
    rng = np.random.default_rng(1)
    c, q = _random_poses(rng, N_POSES)
    xi = _random_twists(rng, N_POSES)
    perturb = jax.jit(jax.vmap(lambda c, q, xi, t: (
        c + t * xi[:3], cr.quat_multiply(cr.quat_exp(t * xi[3:]), q)), in_axes=(0, 0, 0, None)))
    theta_up = _evaluate(p, *perturb(c, q, xi, JAC_FD_STEP))["theta"]
    theta_dn = _evaluate(p, *perturb(c, q, xi, -JAC_FD_STEP))["theta"]
    fd = (theta_up - theta_dn) / (2 * JAC_FD_STEP)
    e = _evaluate(p, c, q, xi)
    k_xi = np.einsum("bij,bj->bi", e["K"], np.asarray(xi))
    np.testing.assert_allclose(e["theta_dot"], k_xi, rtol=ROUNDOFF_TOL,  # joints() = K xi
                               atol=ROUNDOFF_TOL * np.max(np.abs(k_xi)))
    tol = JAC_FD_RTOL * np.max(np.abs(k_xi), axis=1, keepdims=True)
    np.testing.assert_array_less(np.abs(fd - k_xi), np.broadcast_to(tol, fd.shape))
    JK = e["J"] @ e["K"]
    np.testing.assert_allclose(JK, np.broadcast_to(np.eye(6), JK.shape), atol=JK_ATOL)
    # K = B^-1 A (eq. 38) and B = diag(r rho) = diag(r^2 theta) (eq. 41).
    np.testing.assert_allclose(e["K"], np.linalg.solve(e["B"], e["A"]), rtol=ROUNDOFF_TOL,
                               atol=ROUNDOFF_TOL * np.max(np.abs(e["K"])))
    diag = np.diagonal(e["B"], axis1=1, axis2=2)
    np.testing.assert_allclose(diag, float(p.pulley_radius) ** 2 * e["theta"], rtol=ROUNDOFF_TOL)
    # The kinematics stays well conditioned over this workspace (params notes: cond(A) <= 15
    # on the trajectory; somewhat worse off-axis and tilted).
    assert np.max(np.linalg.cond(e["A"])) < 50


def _fk_batch(p, theta, c_guess, q_guess):
    def one(theta, c_guess, q_guess):
        c, q, residual = cr.forward_kinematics(p, theta, c_guess, q_guess)
        mismatch = jnp.max(jnp.abs(cr.inverse_kinematics(p, c, q) - theta))
        return c, q, residual, cr.quat_to_rotation(q), mismatch

    return jax.vmap(one)(theta, c_guess, q_guess)


_fk_batch_jit = _jit(_fk_batch)  # both FK tests use N_POSES rows: one compile


def test_forward_kinematics_inverts_ikp(p):
    rng = np.random.default_rng(2)
    c, q = _random_poses(rng, N_POSES)
    d = rng.normal(size=(N_POSES, 3))
    dc = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0, 0.03, (N_POSES, 1))
    axis = rng.normal(size=(N_POSES, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    dphi = axis * np.deg2rad(rng.uniform(-3, 3, (N_POSES, 1)))
    c_guess = c + jnp.asarray(dc)
    q_guess = jnp.asarray(_np_quat_multiply(_np_quat(dphi), np.asarray(q)))
    e = _evaluate(p, c, q)
    c_fk, q_fk, residual, R_fk, _ = _fk_batch_jit(p, jnp.asarray(e["theta"]), c_guess, q_guess)
    R = jax.vmap(cr.quat_to_rotation)(q)
    np.testing.assert_allclose(c_fk, c, atol=FK_ATOL)
    np.testing.assert_allclose(R_fk, R, atol=FK_ATOL)
    sign = np.sign(np.sum(np.asarray(q_fk) * np.asarray(q), axis=1, keepdims=True))
    np.testing.assert_allclose(sign * q_fk, q, atol=FK_ATOL)
    np.testing.assert_allclose(np.sum(np.asarray(q_fk) ** 2, axis=1), 1.0, atol=QUAT_NORM_ATOL)
    # Residual in rad: FK_ATOL in length is FK_ATOL / r in pulley angle.
    assert np.max(residual) < FK_ATOL / float(p.pulley_radius)


def test_forward_kinematics_reports_failure(p):
    c_guess = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.8]), (N_POSES, 3))
    q_guess = jnp.broadcast_to(IDENTITY, (N_POSES, 4))
    theta = _evaluate(p, c_guess, q_guess)["theta"]
    # Impossible: every cable at 10..40 % of its length (0.1-0.5 m cables cannot hold
    # a 0.3 m platform between anchors 1.5-1.9 m apart).
    scale = 0.1 + 0.3 * np.arange(N_POSES) / N_POSES
    bad = jnp.asarray(theta * scale[:, None])
    _, _, residual, _, mismatch = _fk_batch_jit(p, bad, c_guess, q_guess)
    assert np.all(np.asarray(residual) > FK_FAIL_RESIDUAL), residual
    # The residual is the true IKP mismatch of the pose returned.
    np.testing.assert_allclose(residual, mismatch, rtol=ROUNDOFF_TOL)


# ------------------------------------------------------------------ the model


def test_model_terms_predict_plant_without_gyroscopic_term(p):
    """With gyroscopic = 0 the paper's joint-space model (52)-(55) is the plant exactly.

    With the default gyroscopic = 1 the plant differs by exactly J^T [0, omega x I_w omega].
    The viscous coefficient is raised 40x so that K_nu theta_dot dominates h_N: a
    wrong sign of K_nu (paper-notes item 4) would be a 100 % mismatch.
    """
    rng = np.random.default_rng(3)
    n = N_EVAL
    c, q = _random_poses(rng, n)
    twist = _random_twists(rng, n, v_scale=0.5, w_scale=5.0)  # high angular velocity
    pv = _replace(p, viscous_friction=2e-3)
    e0 = _evaluate(pv, c, q, twist)  # torques only affect the accelerations: get the holding torque
    tau = e0["h_rest"] + rng.normal(scale=0.01, size=(n, 6))
    e = _evaluate(pv, c, q, twist, jnp.asarray(tau))
    M, h = e["M"], e["h"]
    assert M.shape == (n, 6, 6) and h.shape == (n, 6)
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2), rtol=ROUNDOFF_TOL,
                               atol=ROUNDOFF_TOL * np.max(np.abs(M)))
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # h_N at rest is the gravity term J^T M_e w_g (55), and it winds every cable in.
    w_g = np.array([0.0, 0.0, float(p.gravity), 0.0, 0.0, 0.0])
    np.testing.assert_allclose(e["h_rest"], np.einsum("bji,bjk,k->bi", e["J"], e["Me"], w_g),
                               atol=ROUNDOFF_TOL * np.max(np.abs(e["h_rest"])))
    assert np.all(e["h_rest"] < 0)
    assert np.max(np.abs(h - e["h_rest"])) > 3 * np.max(np.abs(e["h_rest"]))  # velocity terms
    model = np.linalg.solve(M, (tau - h)[..., None])[..., 0]
    scale = np.max(np.abs(model), axis=1, keepdims=True)
    tol = np.broadcast_to(MODEL_RTOL * scale, model.shape)
    np.testing.assert_array_less(np.abs(e["acc_no_gyro"] - model), tol)
    # gyroscopic = 1: the unmodelled term exists and is exactly the missing wrench.
    diff = np.max(np.abs(e["acc"] - model) / scale, axis=1)
    assert np.all(diff > 1e3 * MODEL_RTOL), diff
    with_gyro = np.linalg.solve(M, (tau - h - e["gyro"])[..., None])[..., 0]
    np.testing.assert_array_less(np.abs(e["acc"] - with_gyro), tol)


# ------------------------------------------------------------------ the plant


@pytest.mark.parametrize("pose", ["start", "tilted"])
def test_static_equilibrium_holds_with_positive_tensions(p, pose):
    if pose == "start":
        c, q = cr.default_trajectory().start, IDENTITY
    else:
        c, q = jnp.array([0.1, -0.12, 1.1]), jnp.asarray(_np_quat(np.deg2rad([5.0, -4.0, 3.0]))[0])
    s0 = cr.initial_state(p, c, q)
    tau = jnp.asarray(_evaluate(p, s0.position, s0.quat)["h_rest"][0])
    assert np.all(np.asarray(tau) < 0)  # holding the load winds every cable in (item 8)
    s, _ = _rollout_jit(p, s0, jnp.broadcast_to(tau, (N_ROLLOUT, 6)), _dts(N_ROLLOUT))
    np.testing.assert_allclose(s.position, s0.position, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.quat, s0.quat, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.velocity, 0.0, atol=EQUILIBRIUM_ATOL)
    np.testing.assert_allclose(s.angular_velocity, 0.0, atol=EQUILIBRIUM_ATOL)
    t = _evaluate(p, s0.position, s0.quat, tau=tau)["tensions"][0]
    assert np.all(t > 0), t
    # At rest the pulley balance is r t = -tau (item 8).
    np.testing.assert_allclose(t, -np.asarray(tau) / float(p.pulley_radius), rtol=ROUNDOFF_TOL)


def test_energy_drift_converges_at_fourth_order(p):
    """Unforced and frictionless, the bilateral rigid-cable system conserves energy
    (platform + pulleys + gravity; the gyroscopic term does no work), and RKMK4
    drifts as h^4. 0.4 s of motion with substeps of about 20, 10 and 5 ms and a
    brisk twist put the coarsest drift (~1e-7 J) far above round-off (~1e-15 J)
    at the finest (~4e-10 J).

    The substep is refined through the control period, keeping the default
    `substeps` so that the compiled rollout is shared;
    `test_substeps_equal_finer_control_steps` shows that this is the same
    arithmetic as raising `substeps`.
    """
    pf = _replace(p, viscous_friction=0.0)
    s0 = cr.initial_state(pf, jnp.array([0.05, -0.05, 0.9]), _np_quat([0.05, -0.03, 0.02])[0],
                          jnp.array([0.2, -0.2, 0.3]), jnp.array([3.0, 4.0, -3.0]))
    e_start = _evaluate(pf, s0.position, s0.quat, _twist(s0))["energy"][0]
    drifts, h_sub = [], []
    for n_sub in (20, 40, 80):  # substeps over 0.4 s
        n = -(-n_sub // pf.substeps)  # control steps; the rest of the scan has period 0
        assert n <= N_ROLLOUT
        s, (positions, _) = _rollout_jit(pf, s0, jnp.zeros((N_ROLLOUT, 6)), _dts(n, 0.4 / n))
        assert 0.4 < float(positions[n - 1, 2]) < 1.0  # stayed in the workspace
        e_end = _evaluate(pf, s.position, s.quat, _twist(s))["energy"][0]
        drifts.append(abs(e_end - e_start))
        h_sub.append(0.4 / (n * pf.substeps))
    drifts, h_sub = np.array(drifts), np.array(h_sub)
    assert drifts[-1] > 1e-13, drifts  # still above round-off
    orders = np.log(drifts[:-1] / drifts[1:]) / np.log(h_sub[:-1] / h_sub[1:])
    assert np.all(orders >= MIN_ORDER), (drifts, orders)


def test_quaternion_stays_normalised_over_long_rotating_rollout(p):
    """2 s of free tumbling (gravity and friction off, zero torque)."""
    pf = _replace(p, gravity=0.0, viscous_friction=0.0)
    s = cr.initial_state(pf, jnp.array([0.0, 0.0, 0.9]), IDENTITY, jnp.zeros(3),
                         jnp.array([0.5, -0.4, 2.0]))
    e0 = _evaluate(pf, s.position, s.quat, _twist(s))["energy"][0]
    angle = 0.0
    for _ in range(10):  # 10 x 0.2 s
        q_prev = s.quat
        s, (_, norms) = _rollout_jit(pf, s, jnp.zeros((N_ROLLOUT, 6)), _dts(N_ROLLOUT))
        np.testing.assert_allclose(norms, 1.0, atol=QUAT_NORM_ATOL)
        angle += 2 * np.arccos(min(1.0, abs(float(jnp.dot(q_prev, s.quat)))))
    assert angle > 1.0  # it really rotated
    # Energy is conserved to integration accuracy (nothing does work).
    e1 = _evaluate(pf, s.position, s.quat, _twist(s))["energy"][0]
    np.testing.assert_allclose(e1, e0, rtol=TUMBLE_ENERGY_RTOL)


def test_cable_tensions_positive_along_default_trajectory(p):
    """Computed torque along the quintic move (up and down) keeps every cable taut.

    pose(t) = a + s(t/T) (b - a), s = 10 tau^3 - 15 tau^4 + 6 tau^5, orientation
    fixed; theta_ref(t) = IKP(pose(t)), theta_dot = K xdot, theta_ddot by nested
    jvp in time; tau = M theta_ddot + h_N(theta_dot) at the reference.
    """
    traj = cr.default_trajectory()
    n = N_EVAL // 2  # 50 instants per direction
    ts = jnp.tile(jnp.linspace(0.0, traj.duration, n), 2)
    a = jnp.concatenate([jnp.broadcast_to(traj.start, (n, 3)), jnp.broadcast_to(traj.end, (n, 3))])
    b = jnp.concatenate([jnp.broadcast_to(traj.end, (n, 3)), jnp.broadcast_to(traj.start, (n, 3))])

    @jax.jit
    @jax.vmap
    def reference(t, a, b):
        def pos(t):
            tau = t / traj.duration
            return a + (10 * tau**3 - 15 * tau**4 + 6 * tau**5) * (b - a)

        def d_dt(f):
            return lambda t: jax.jvp(f, (t,), (jnp.ones_like(t),))[1]

        theta = lambda t: cr.inverse_kinematics(p, pos(t), IDENTITY)  # noqa: E731
        return (pos(t), d_dt(pos)(t), d_dt(d_dt(pos))(t), d_dt(theta)(t),
                d_dt(d_dt(theta))(t))

    c, cdot, cddot, theta_dot_ad, theta_ddot = reference(ts, a, b)
    q = jnp.broadcast_to(IDENTITY, (2 * n, 4))
    twist = jnp.concatenate([cdot, jnp.zeros_like(cdot)], axis=1)
    e = _evaluate(p, c, q, twist)
    np.testing.assert_allclose(e["theta_dot"], theta_dot_ad, rtol=ROUNDOFF_TOL,
                               atol=ROUNDOFF_TOL * np.max(np.abs(theta_dot_ad)))
    tau = np.einsum("bij,bj->bi", e["M"], np.asarray(theta_ddot)) + e["h"]
    e = _evaluate(p, c, q, twist, jnp.asarray(tau))
    # The plant, fed the computed torque, follows the reference's joint acceleration
    # (omega = 0 here, so the unmodelled gyroscopic term vanishes).
    np.testing.assert_allclose(e["acc"], theta_ddot, atol=MODEL_RTOL * np.max(np.abs(theta_ddot)))
    tens = e["tensions"]
    assert np.all(tens > 0), np.min(tens)
    # cable_robot.toml's design notes quote tensions within [0.67, 1.76] N on both moves.
    assert 0.6 < np.min(tens) and np.max(tens) < 1.9, (np.min(tens), np.max(tens))
    assert float(np.max(np.abs(cddot))) > 5.0  # the move is dynamic (peak 5.5 m/s^2)


def test_substeps_equal_finer_control_steps(p):
    """step with substeps = k over dt is k steps of substeps = 1 over dt / k."""
    k = max(p.substeps, 2)  # the default (shared compile) unless it is 1
    pk = dataclasses.replace(p, substeps=k)
    s0 = cr.initial_state(p, jnp.array([0.02, 0.03, 0.7]), _np_quat([0.1, 0.0, 0.05])[0],
                          jnp.array([0.1, 0.0, -0.2]), jnp.array([1.0, -2.0, 0.5]))
    tau = jnp.asarray(0.9 * _evaluate(p, s0.position, s0.quat)["h_rest"][0])
    dt = 0.01
    coarse, _ = _rollout_jit(pk, s0, jnp.broadcast_to(tau, (N_ROLLOUT, 6)), _dts(1, dt))
    step1 = _jit(cr.step)
    p1 = dataclasses.replace(p, substeps=1)
    ref = s0
    for _ in range(k):
        ref = step1(p1, ref, tau, dt / k)
    for a, b in zip(jax.tree_util.tree_leaves(coarse), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_allclose(a, b, rtol=SAME_ARITHMETIC_RTOL, atol=SAME_ARITHMETIC_RTOL)
    # ...and it is not one substep of dt (the substeps are really taken).
    one = step1(p1, s0, tau, dt)
    gap = jnp.max(jnp.abs(one.angular_velocity - coarse.angular_velocity))
    scale = float(jnp.max(jnp.abs(coarse.angular_velocity)))
    assert float(gap) > 1e3 * SAME_ARITHMETIC_RTOL * scale


GRAD_FIELDS = ("mass", "pulley_radius", "viscous_friction", "pulley_inertia", "gravity")


def test_parameter_gradients_match_finite_differences(p):
    """jax.grad of a 20-step open-loop rollout loss w.r.t. physical parameters."""
    s0 = cr.initial_state(p, jnp.array([0.03, -0.02, 0.8]), _np_quat([0.03, 0.02, -0.05])[0],
                          jnp.array([0.05, -0.1, 0.2]), jnp.array([0.5, -0.3, 0.8]))
    rng = np.random.default_rng(4)
    hold = _evaluate(p, s0.position, s0.quat)["h_rest"][0]
    taus = jnp.asarray(hold + rng.normal(scale=2e-3, size=(20, 6)))
    dts = jnp.full(20, DT)
    w = jnp.asarray(rng.normal(size=3))

    def loss(values):
        pv = dataclasses.replace(p, **dict(zip(GRAD_FIELDS, values)))
        s, (positions, _) = _rollout(pv, s0, taus, dts)
        return jnp.sum(positions @ w) + 10.0 * jnp.sum(s.angular_velocity**2)

    values = tuple(getattr(p, f) for f in GRAD_FIELDS)
    # One compile serves the gradient and the finite differences: reverse mode through
    # the robot step is the most expensive compile of the suite (~25 CPU-s).
    value_and_grad = _jit(jax.value_and_grad(loss))
    _, grads = value_and_grad(values)
    for i, name in enumerate(GRAD_FIELDS):
        h = FD_REL_STEP * float(values[i])
        up = tuple(v + h if j == i else v for j, v in enumerate(values))
        dn = tuple(v - h if j == i else v for j, v in enumerate(values))
        fd = (float(value_and_grad(up)[0]) - float(value_and_grad(dn)[0])) / (2 * h)
        assert np.isfinite(float(grads[i])), name
        np.testing.assert_allclose(float(grads[i]), fd, rtol=FD_RTOL, err_msg=name)
        assert abs(fd) > 0, name


def test_jit_vmap_over_params_and_states_equals_per_item(p):
    n = 6
    rng = np.random.default_rng(5)
    # A full params pytree with a leading batch axis on every leaf; three fields varied.
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), p)
    batch = dataclasses.replace(
        batch, mass=jnp.asarray(rng.uniform(0.4, 0.9, n)),
        pulley_radius=jnp.asarray(rng.uniform(0.015, 0.025, n)),
        viscous_friction=jnp.asarray(rng.uniform(0.0, 1e-4, n)))
    c, q = _random_poses(rng, n)
    states = _states(c, q, _random_twists(rng, n, 0.2, 0.5))
    taus = jnp.asarray(_evaluate(p, c, q)["h_rest"])
    out = _jit(jax.vmap(cr.step, in_axes=(0, 0, 0, None)))(batch, states, taus, DT)
    for i in range(n):
        pi, si = (jax.tree_util.tree_map(lambda x, i=i: x[i], t) for t in (batch, states))
        # One step of DT through the shared compiled rollout (the other steps have period 0).
        ref, _ = _rollout_jit(pi, si, jnp.broadcast_to(taus[i], (N_ROLLOUT, 6)), _dts(1))
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
            np.testing.assert_allclose(b[i], a, rtol=SAME_ARITHMETIC_RTOL,
                                       atol=SAME_ARITHMETIC_RTOL)
    assert len(np.unique(np.asarray(out.velocity[:, 2]))) == n


def test_joints_initial_state_and_sign_convention(p):
    c, q = jnp.array([0.02, 0.01, 1.0]), jnp.array([2.0, 0.02, -0.04, 0.06])  # unnormalised
    s = cr.initial_state(p, c, q, 0.1, jnp.array([0.2, 0.0, -0.1]))
    np.testing.assert_allclose(jnp.sum(s.quat**2), 1.0, atol=QUAT_NORM_ATOL)
    assert s.velocity.shape == (3,) and s.angular_velocity.shape == (3,)
    e = _evaluate(p, jnp.stack([s.position, s.position - jnp.array([0.0, 0.0, 0.01])]),
                  jnp.stack([s.quat, s.quat]))
    v = s.position + np.asarray(p.a_local) @ np.asarray(cr.quat_to_rotation(s.quat)).T - p.b
    np.testing.assert_allclose(e["theta"][0], np.linalg.norm(v, axis=1) / float(p.pulley_radius),
                               rtol=ROUNDOFF_TOL)
    # theta grows as the cable pays out: moving down lengthens every cable.
    assert np.all(e["theta"][1] > e["theta"][0])
