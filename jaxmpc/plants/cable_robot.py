"""6-DOF suspended cable-driven parallel robot: kinematics, model and plant.

Conventions (paper eqs. (34)-(55), paper-notes items 4, 7, 8):
  * World frame: origin at the floor centre, z up, gravity along -z.
  * Pose: position c (3,) [m] of the end-effector's centre of mass and unit
    quaternion q (4,) [w, x, y, z] rotating body into world axes.
  * Twist xdot = [cdot (3,) [m/s], omega (3,) [rad/s]], both in world axes.
  * Cable i runs from frame point b_i to platform point a_i = c + R a'_i; its
    length rho_i = |a_i - b_i| and the pulley angle theta_i = rho_i / r
    (rho = r theta, eq. (37)): **theta grows as the cable pays out.**
  * A taut cable pulls its pulley toward paying out, so holding the load takes
    winding (negative) torque: at rest tau_i = -r t_i with tension t_i >= 0.

Kinematics:
  A xdot = B thetadot (38) with A rows [v_i, (R a'_i) x v_i] (42)-(43),
  v_i = a_i - b_i, B = diag(r^2 theta) = diag(r rho) (41), J = A^-1 B (45).
  K = J^-1 = B^-1 A maps the twist to pulley rates and needs no solve.

Plant (the truth): rigid-body Newton-Euler in Cartesian coordinates with the
pulley inertia I_p and viscous friction K_nu reflected through rigid cables:
  (M_e + K^T I_p K) xddot = K^T tau - K^T I_p Kdot xdot - K^T K_nu K xdot
                            - [0, omega x I_w omega] - M_e w_g
where M_e = blockdiag(m I_3, I_w), I_w = R diag(I) R^T, w_g = [0, 0, g, 0, 0, 0].
It keeps the gyroscopic term omega x I_w omega, which the paper's model (51)
omits. Integration is RK4 in the Lie algebra (Runge-Kutta-Munthe-Kaas): the
orientation is q = exp(phi) q_0 within each substep, so it stays on SO(3), and
the quaternion is renormalised after each substep.

Model (the controller's belief, eqs. (52)-(55), with +K_nu as in note 4):
  M(theta) = I_p + J^T M_e J,   h_N = J^T M_e Jdot thetadot + K_nu thetadot + J^T M_e w_g.
Jdot thetadot comes from `jax.jvp` of K along the twist: Jdot = -J Kdot J.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc.core import integrators, linalg
from jaxmpc.core.pytree import pytree_dataclass
from jaxmpc.plants import cable_kernels
from jaxmpc.core.quaternions import (dexp_inv, quat_exp, quat_multiply, quat_normalize, quat_rate,
                                     quat_to_rotation)

N_CABLES = 6
_STATIC = ("substeps", "gyroscopic", "integrator")
RK4, SEMI_IMPLICIT_EULER = cable_kernels.RK4, cable_kernels.SEMI_IMPLICIT_EULER


@pytree_dataclass(static=_STATIC)
class CableRobotParams:
    """Cable-robot parameters (SI units); float fields are pytree leaves.

    Actuator fields are scalars shared by the six axes; a (6,) array also
    works everywhere (per-axis mismatch).

    Attributes:
      gravity: [m/s^2], along -z.
      b: (6, 3) frame attachment points (pulley exits), world [m].
      mass: end-effector mass [kg].
      inertia_diag: (3,) principal inertia about the CoM, body axes [kg m^2].
      a_local: (6, 3) platform attachment points, body frame [m].
      pulley_radius: r [m].
      pulley_inertia: I_p per axis [kg m^2].
      viscous_friction: K_nu per axis [N m s / rad].
      torque_constant: K_m per axis [N m / A].
      current_limit: |u| bound [A].
      encoder_counts_per_rev: [counts/rev].
      servo_rate_hz: control rate [Hz].
      substeps: integrator substeps per plant step (static).
      gyroscopic: 1 to keep omega x I omega in the plant, 0 to drop it (static;
        0 only for the model-consistency test).
      integrator: RK4 (0, default: RK-Munthe-Kaas 4) or SEMI_IMPLICIT_EULER
        (1: symplectic Euler, 1st order, one evaluation per substep) (static).
    """

    gravity: jax.Array
    b: jax.Array
    mass: jax.Array
    inertia_diag: jax.Array
    a_local: jax.Array
    pulley_radius: jax.Array
    pulley_inertia: jax.Array
    viscous_friction: jax.Array
    torque_constant: jax.Array
    current_limit: jax.Array
    encoder_counts_per_rev: jax.Array
    servo_rate_hz: jax.Array
    substeps: int = 2
    gyroscopic: int = 1
    integrator: int = 0


@pytree_dataclass()
class Trajectory:
    """The paper's test move: a quintic between two positions, orientation fixed.

    Attributes:
      start, end: (3,) positions [m]; identity orientation.
      duration: [s].
      horizon_velocity, horizon_position: H_p the paper used.
    """

    start: jax.Array
    end: jax.Array
    duration: jax.Array
    horizon_velocity: jax.Array
    horizon_position: jax.Array


# --------------------------------------------------------------- kinematics


def cable_vectors(p: CableRobotParams, position: jax.Array, quat: jax.Array):
    """Cable vectors v_i = a_i - b_i (6, 3) [m] and R a'_i (6, 3) [m], world axes."""
    ra = linalg.matmul(p.a_local, quat_to_rotation(quat).T)
    return position + ra - p.b, ra


def cable_lengths(p: CableRobotParams, position, quat) -> jax.Array:
    """rho (6,) [m], eq. (34)."""
    v, _ = cable_vectors(p, position, quat)
    return jnp.sqrt(jnp.sum(v * v, axis=-1))


def inverse_kinematics(p: CableRobotParams, position: jax.Array, quat: jax.Array) -> jax.Array:
    """Pulley angles theta = rho / r (6,) [rad] for a pose (eqs. (34)-(37))."""
    return cable_lengths(p, position, quat) / p.pulley_radius


def velocity_matrices(p: CableRobotParams, position, quat) -> tuple[jax.Array, jax.Array]:
    """(A (6, 6) [m, m^2], B (6, 6) [m^2]) with A xdot = B thetadot, eqs. (38)-(43)."""
    v, ra = cable_vectors(p, position, quat)
    A = jnp.concatenate([v, jnp.cross(ra, v)], axis=-1)
    rho = jnp.sqrt(jnp.sum(v * v, axis=-1))
    return A, jnp.diag(p.pulley_radius * rho * jnp.ones(N_CABLES, rho.dtype))


def inverse_jacobian(p: CableRobotParams, position, quat) -> jax.Array:
    """K = J^-1 = B^-1 A (6, 6): thetadot [rad/s] = K xdot. No solve needed."""
    v, ra = cable_vectors(p, position, quat)
    rho = jnp.sqrt(jnp.sum(v * v, axis=-1))
    A = jnp.concatenate([v, jnp.cross(ra, v)], axis=-1)
    return A / (p.pulley_radius * rho)[:, None]


def jacobian(p: CableRobotParams, position, quat) -> jax.Array:
    """J = A^-1 B (6, 6): twist [m/s, rad/s] = J thetadot [rad/s], eqs. (44)-(45)."""
    A, B = velocity_matrices(p, position, quat)
    return linalg.solve(A, B)


# Newton iterations of the FK inside a closed loop, warm-started from the last period's
# estimate advanced by its twist over the period (`model_from_joints`). Measured on the
# paper's move (float64, position MPC, 3 s, quantised encoders): the joint-angle residual
# is 5.8e-7 rad after 1 iteration and 4.3e-14 rad after 2, against an encoder count of
# 7.7e-4 rad (1 iteration: 7.5e-4 counts, inside the 1e-3-count budget the integrator is
# chosen by); the sse agrees to 2e-7 with 2 iterations. (From the last estimate itself,
# not advanced, it is 9.7e-5 rad after 1 and 6.3e-11 rad after 2.) So 1.
CLOSED_LOOP_FK_ITERATIONS = 1


def forward_kinematics(
    p: CableRobotParams,
    theta: jax.Array,
    position_guess: jax.Array,
    quat_guess: jax.Array,
    iterations: int = 4,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Numerical direct kinematics: Newton on the IKP residual.

    Each iteration linearises theta(x) with K = dtheta/dx and takes the pose
    step dx = -K^-1 (IK(x) - theta) = -A^-1 B (IK(x) - theta), applying the
    rotation part as q <- exp(dphi) q. The count is fixed (static), so it jits;
    convergence is quadratic from a warm start a few cm and degrees off.

    Args:
      theta: (6,) measured pulley angles [rad].
      position_guess: (3,) [m]; quat_guess: (4,) unit quaternion.
      iterations: Newton iterations (static).
    Returns:
      position (3,) [m], quat (4,), residual = max_i |IK(x)_i - theta_i| [rad]
      after the last iteration (large when it did not converge).
    """
    # Unrolled scalar arithmetic (jaxmpc.plants.cable_kernels): same steps.
    return _fk_kernel(p, theta, position_guess, quat_guess, iterations)


# The kernels' values with the array versions' derivatives (the same maths, equal to 1e-12
# in float64: tests/test_cable_kernels.py). Why: forward mode through the unrolled scalar
# kernels makes XLA:CPU re-fuse their long scalar chains into every tangent, and the
# closed-loop Jacobian (36 tangents: jaxmpc.stability, the tuner's rho constraint) compiled
# for over 20 minutes; through the array versions it compiles in a minute or two.
@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def _fk_kernel(p, theta, position_guess, quat_guess, iterations):
    return cable_kernels.forward_kinematics(p, theta, position_guess, quat_guess, iterations)


@_fk_kernel.defjvp
def _fk_kernel_jvp(iterations, primals, tangents):
    _, tangent = jax.jvp(lambda *a: forward_kinematics_reference(*a, iterations), primals,
                         tangents)
    return _fk_kernel(*primals, iterations), tangent


@jax.custom_jvp
def _terms_kernel(p, position, quat, theta_dot):
    return cable_kernels.terms(p, position, quat, theta_dot)


@_terms_kernel.defjvp
def _terms_kernel_jvp(primals, tangents):
    _, tangent = jax.jvp(functools.partial(terms_reference, twist=True), primals, tangents)
    return _terms_kernel(*primals), tangent


def forward_kinematics_reference(p: CableRobotParams, theta, position_guess, quat_guess,
                                  iterations: int = 4):
    """`forward_kinematics` with jnp arrays (the test oracle and the old path)."""
    position, quat = position_guess, quat_guess
    for _ in range(iterations):
        v, ra = cable_vectors(p, position, quat)
        rho = jnp.sqrt(jnp.sum(v * v, axis=-1))
        A = jnp.concatenate([v, jnp.cross(ra, v)], axis=-1)
        err = rho / p.pulley_radius - theta
        dx = -linalg.solve(A, p.pulley_radius * rho * err)
        position = position + dx[:3]
        quat = quat_normalize(quat_multiply(quat_exp(dx[3:]), quat))
    residual = jnp.max(jnp.abs(inverse_kinematics(p, position, quat) - theta))
    return position, quat, residual


# ------------------------------------------------------------ inertia, model


def spatial_inertia(p: CableRobotParams, quat: jax.Array) -> jax.Array:
    """M_e (6, 6) = blockdiag(m I_3, R diag(I) R^T), eq. (49) in world axes."""
    R = quat_to_rotation(quat)
    rot = linalg.matmul(R * p.inertia_diag, R.T)
    top = jnp.concatenate([p.mass * jnp.eye(3, dtype=rot.dtype), jnp.zeros((3, 3), rot.dtype)], 1)
    bottom = jnp.concatenate([jnp.zeros((3, 3), rot.dtype), rot], 1)
    return jnp.concatenate([top, bottom], 0)


def _gravity_twist(p: CableRobotParams, dtype) -> jax.Array:
    """w_g (6,): the acceleration that cancels gravity, [0, 0, g, 0, 0, 0]."""
    return jnp.zeros(6, dtype).at[2].set(p.gravity)


def _kdot_xdot(p, position, quat, twist) -> tuple[jax.Array, jax.Array]:
    """(K, Kdot xdot) along the pose's own motion, with Kdot from `jax.jvp`."""
    tangent = (twist[:3], quat_rate(quat, twist[3:]))
    K, K_dot = jax.jvp(lambda c, q: inverse_jacobian(p, c, q), (position, quat), tangent)
    return K, linalg.matvec(K_dot, twist)


def terms(p: CableRobotParams, position, quat, theta_dot, twist: bool = False):
    """The joint-space model (M, h_N) of eqs. (52)-(55) at a pose.

    Args:
      position: (3,) [m]; quat: (4,); theta_dot: (6,) pulley rates [rad/s].
      twist: also return the twist J theta_dot the model is built on.
    Returns:
      M (6, 6) [kg m^2] and h_N (6,) [N m] (and the twist (6,) [m/s, rad/s]).
    """
    # Unrolled, with Kdot xdot in closed form; `terms_reference` is the
    # array/jvp version it is tested against (and differentiated through: `_terms_kernel`).
    out = _terms_kernel(p, position, quat, theta_dot)
    return out if twist else out[:2]


def terms_reference(p: CableRobotParams, position, quat, theta_dot, twist: bool = False):
    """`terms` with jnp arrays and Kdot from `jax.jvp` (the test oracle)."""
    J = jacobian(p, position, quat)
    xdot = linalg.matvec(J, theta_dot)
    _, kdot_xdot = _kdot_xdot(p, position, quat, xdot)
    jdot_thetadot = -linalg.matvec(J, kdot_xdot)
    Me = spatial_inertia(p, quat)
    JtMe = linalg.matmul(J.T, Me)
    M = linalg.matmul(JtMe, J) + jnp.diag(p.pulley_inertia * jnp.ones(N_CABLES, J.dtype))
    h_n = (linalg.matvec(JtMe, jdot_thetadot + _gravity_twist(p, J.dtype))
           + p.viscous_friction * theta_dot)
    return (M, h_n, xdot) if twist else (M, h_n)


def advance_pose(position, quat, twist, dt):
    """The pose after dt [s] at a constant twist (6,) [m/s, rad/s] (world axes):
    (position + dt cdot (3,), exp(dt omega) q (4,), renormalised)."""
    return (position + dt * twist[:3],
            quat_normalize(quat_multiply(quat_exp(dt * twist[3:]), quat)))


def model_from_joints(p: CableRobotParams, theta, theta_dot, guess, Ts,
                      iterations: int = CLOSED_LOOP_FK_ITERATIONS, reference: bool = False):
    """What a model-based controller computes from the measured joints each period.

    The FK pose from the warm start `guess` (`iterations` Newton steps), the model
    terms (M, h_N) at that pose, and the next period's warm start: the pose advanced
    by its twist J theta_dot over Ts (a second-order predictor: one Newton step from it
    lands where two from the unadvanced pose do; CLOSED_LOOP_FK_ITERATIONS).

    Args:
      theta, theta_dot: (6,) measured pulley angles [rad] and rates [rad/s].
      guess: (position (3,) [m], quat (4,)), this period's warm start.
      Ts: the control period [s]; reference: use the array versions
        (`forward_kinematics_reference`, `terms_reference`) instead of the kernels.
    Returns:
      (M (6, 6), h_N (6,), next guess (position, quat), FK residual () [rad]).
    """
    fk, model = ((forward_kinematics_reference, terms_reference) if reference
                 else (forward_kinematics, terms))
    position, quat, residual = fk(p, theta, guess[0], guess[1], iterations)
    M, h, xdot = model(p, position, quat, theta_dot, twist=True)
    return M, h, advance_pose(position, quat, xdot, Ts), residual


def mass_matrix(p: CableRobotParams, position, quat) -> jax.Array:
    """M(theta) = I_p + J^T M_e J (6, 6) [kg m^2], eq. (52)."""
    return terms(p, position, quat, jnp.zeros(N_CABLES, jnp.result_type(position)))[0]


def bias(p: CableRobotParams, position, quat, theta_dot) -> jax.Array:
    """h_N = J^T M_e Jdot thetadot + K_nu thetadot + J^T M_e w_g (6,) [N m], eqs. (53)-(55)."""
    return terms(p, position, quat, theta_dot)[1]


# -------------------------------------------------------------------- plant


class CableRobotState(NamedTuple):
    """Plant state in Cartesian coordinates.

    Attributes:
      position: (3,) CoM position [m]; quat: (4,) orientation [w, x, y, z];
      velocity: (3,) [m/s]; angular_velocity: (3,) world axes [rad/s].
    """

    position: jax.Array
    quat: jax.Array
    velocity: jax.Array
    angular_velocity: jax.Array


def initial_state(p: CableRobotParams, position, quat, velocity=0.0, angular_velocity=0.0):
    """A plant state from a pose and (optional) twist."""
    dtype = jnp.result_type(p.mass)
    as3 = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (3,))  # noqa: E731
    return CableRobotState(
        as3(position), quat_normalize(jnp.asarray(quat, dtype)), as3(velocity),
        as3(angular_velocity),
    )


def _twist(state: CableRobotState) -> jax.Array:
    return jnp.concatenate([state.velocity, state.angular_velocity])


def accelerations(p: CableRobotParams, position, quat, twist, torque):
    """(xddot (6,), K, Kdot xdot): the plant's Cartesian accelerations [m/s^2, rad/s^2]."""
    K, kdot_xdot = _kdot_xdot(p, position, quat, twist)
    Me = spatial_inertia(p, quat)
    KtIp = K.T * p.pulley_inertia
    Mc = Me + linalg.matmul(KtIp, K)
    omega = twist[3:]
    gyro = jnp.cross(omega, linalg.matvec(Me[3:, 3:], omega)) * p.gyroscopic
    wrench = (
        linalg.matvec(K.T, torque - p.viscous_friction * linalg.matvec(K, twist))
        - linalg.matvec(KtIp, kdot_xdot)
        - jnp.concatenate([jnp.zeros(3, gyro.dtype), gyro])
        - linalg.matvec(Me, _gravity_twist(p, Me.dtype))
    )
    return linalg.cho_solve(Mc, wrench), K, kdot_xdot


def _substep(p: CableRobotParams, state: CableRobotState, torque, h) -> CableRobotState:
    """One RKMK4 substep: RK4 on (c, phi, v, omega) with q = exp(phi) q_0."""
    q0 = state.quat

    def f(y):
        c, phi, v, w = y
        xdd, _, _ = accelerations(p, c, quat_multiply(quat_exp(phi), q0), jnp.concatenate([v, w]),
                                   torque)
        return (v, dexp_inv(phi, w), xdd[:3], xdd[3:])

    y0 = (state.position, jnp.zeros_like(state.position), state.velocity, state.angular_velocity)
    c, phi, v, w = integrators.rk4(f, y0, h)
    return CableRobotState(c, quat_normalize(quat_multiply(quat_exp(phi), q0)), v, w)


def step(p: CableRobotParams, state: CableRobotState, torque: jax.Array, dt) -> CableRobotState:
    """Advances the plant by dt [s] under constant motor torques (6,) [N m].

    p.integrator RK4: p.substeps RK-Munthe-Kaas 4 substeps; SEMI_IMPLICIT_EULER:
    p.substeps symplectic Euler substeps.
    """
    # Unrolled stages and substeps of scalar arithmetic: about 8x faster at
    # batch 2,048 on the CPU than the scanned array version (`step_reference`).
    return CableRobotState(*cable_kernels.step(
        p, state.position, state.quat, state.velocity, state.angular_velocity, torque, dt,
        p.substeps, p.gyroscopic, p.integrator))


def step_with_tensions(p: CableRobotParams, state: CableRobotState, torque: jax.Array,
                       dt) -> tuple[CableRobotState, jax.Array]:
    """(`step`, `cable_tensions` at the start): the tensions come from the step's first
    plant evaluation (the same state and torques) instead of a second evaluation
    (in the closed loop about 10 % of a control period on the CPU)."""
    s, t = cable_kernels.step(p, state.position, state.quat, state.velocity,
                              state.angular_velocity, torque, dt, p.substeps, p.gyroscopic,
                              p.integrator, tensions=True)
    return CableRobotState(*s), t


def step_reference(p: CableRobotParams, state: CableRobotState, torque, dt) -> CableRobotState:
    """RK4 `step` with jnp arrays, scanned substeps and jvp Kdot (the test oracle)."""
    h = dt / p.substeps
    state, _ = jax.lax.scan(lambda s, _: (_substep(p, s, torque, h), None), state, None,
                            length=p.substeps)
    return state


def joints(p: CableRobotParams, state: CableRobotState) -> tuple[jax.Array, jax.Array]:
    """(theta (6,) [rad], theta_dot (6,) [rad/s]) of the pulleys for a plant state."""
    return cable_kernels.joints(p, state.position, state.quat, state.velocity,
                                state.angular_velocity)


def joint_accelerations(p: CableRobotParams, state: CableRobotState, torque) -> jax.Array:
    """The plant's pulley accelerations thetaddot = K xddot + Kdot xdot (6,) [rad/s^2]."""
    return cable_kernels.joint_accelerations(p, state.position, state.quat, state.velocity,
                                             state.angular_velocity, torque, p.gyroscopic)[0]


def cable_tensions(p: CableRobotParams, state: CableRobotState, torque) -> jax.Array:
    """Cable tensions t (6,) [N] under motor torques (6,) [N m]; positive = taut.

    From each pulley's balance I_p thetaddot = tau + r t - K_nu thetadot.
    """
    return cable_kernels.cable_tensions(p, state.position, state.quat, state.velocity,
                                        state.angular_velocity, torque, p.gyroscopic)


def energy(p: CableRobotParams, state: CableRobotState) -> jax.Array:
    """Total mechanical energy [J]: platform and pulley kinetic energy plus
    gravitational potential (zero at z = 0)."""
    twist = _twist(state)
    _, theta_dot = joints(p, state)
    kinetic = 0.5 * twist @ spatial_inertia(p, state.quat) @ twist
    pulleys = 0.5 * jnp.sum(p.pulley_inertia * theta_dot**2)
    return kinetic + pulleys + p.mass * p.gravity * state.position[2]


__all__ = [
    "advance_pose",
    "CableRobotParams",
    "CLOSED_LOOP_FK_ITERATIONS",
    "CableRobotState",
    "N_CABLES",
    "RK4",
    "SEMI_IMPLICIT_EULER",
    "Trajectory",
    "bias",
    "cable_lengths",
    "cable_tensions",
    "accelerations",
    "cable_vectors",
    "energy",
    "forward_kinematics",
    "initial_state",
    "inverse_jacobian",
    "inverse_kinematics",
    "jacobian",
    "joint_accelerations",
    "joints",
    "mass_matrix",
    "model_from_joints",
    "spatial_inertia",
    "step",
    "step_reference",
    "step_with_tensions",
    "terms",
    "terms_reference",
    "forward_kinematics_reference",
    "velocity_matrices",
]
