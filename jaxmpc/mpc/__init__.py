"""Predictive control laws of the seed paper, as pure functions.

Every function here computes one control input u (motor currents) from one
measured state; nothing keeps state between calls. Write calls for one robot:
batching is `jax.vmap` over any of the arguments (the shapes below are per
instance). H_p is data, not a static argument: it enters the closed forms only
through P1, P2, P3 and 1 + 2 H_p, so it can be vmapped over and, as a real
number, differentiated. Only what fixes array shapes is static: the number of
joints n, the control horizon H_c of the general solver and the maximum
horizon `Hp_max` of the masked (preview and general) laws.

Model (paper eqs. (5)-(9)): the joint acceleration under currents u is
    a = M^-1 (K_tau u - h_N),
with M (n, n) the joint-space inertia [kg m^2], h_N (n,) the lumped Coriolis,
friction and gravity torques [N m] and K_tau (n, n) the diagonal
current-to-torque matrix [N m/A]. M and h_N are frozen over the horizon.
Every law solves for the acceleration and maps it back with
    u = K_tau^-1 (h_N + M a),
so no law ever inverts M (as in the paper). **K_tau must be diagonal**: the
laws divide by `jnp.diagonal(K_tau)` and ignore off-diagonal entries
(`check_torque_constant` rejects a concrete non-diagonal or singular one).

Closed forms (paper-notes "The two closed-form laws"):
  * velocity (19): minimises J = sum_{n=1}^{H_p} |F(n)|^2 with
    F(n) = qd + n a T_s - (r - d); solution a T_s = -3 (qd - r + d) / (1 + 2 H_p).
  * position (30)-(33): minimises J = sum_n |s(n)|^2 with
    s(n) = q + n qd T_s + (n^2 / 2) a T_s^2 - (r~(n) - d) and the published
    reference predictor (71) r~(n) = r + (n - 1) dr; solution
    a T_s^2 = -2 (P2 qd T_s + q - r + P3 dr + d) / P1.
    P1 = (3H_p^2 + 3H_p - 1)/5 is eq. (31); the appendix's (77) has a typo
    (paper-notes item 1). With the eq. (20) predictor r~(n) = r + n dr the dr
    coefficient is -P2 instead of P3 (`predictor="eq20"`, paper-notes item 2).

Reference timing (paper-notes item 9): under (71) the law puts theta_{k+1} on
r. With a known trajectory, feed r = theta_ref(t_{k+1}) and
dr = theta_ref(t_{k+1}) - theta_ref(t_k); for the velocity law
r = thetadot_ref(t_{k+1}); and for the preview laws
r_future[n - 1] = theta_ref(t_{k+n}).

Reference preview: `*_preview` replace the predictor by a known future
reference r_future (Hp_max, n), masked to n <= H_p. On a linear reference they
reduce to (19)/(30).

General formulation (paper-notes item 5): `general_velocity_control` and
`general_position_control` solve the unconstrained MPC with control horizon
H_c, weights Q and lambda and the causal prediction, by a Cholesky solve of
the (n H_c, n H_c) normal equations.

Layout: `laws` (closed forms and preview), `general` (the (H_c, lambda) solver),
`checks` (input validation), `common` (what they share).

Validation: the laws call the public `check_*` functions, which raise a
`ValueError` naming the argument and its allowed range when a value is
concrete. Under `jit`/`vmap`/`grad` the values are tracers and nothing is
raised; the traced horizon is then clipped into its valid range (so the output
stays finite, NaN-free) and the caller flags invalid variants with
`horizon_is_valid`.

Units: M [kg m^2], h_n [N m], K_tau [N m/A], q [rad], qd [rad/s], r, dr, d in
the units of the controlled output ([rad] for position, [rad/s] for
velocity), Ts [s], u [A].

Example:
    >>> import jax, jax.numpy as jnp
    >>> from jaxmpc import mpc
    >>> M, h, K = jnp.eye(2) * 1e-3, jnp.array([0.1, -0.2]), jnp.eye(2) * 0.03
    >>> q, qd = jnp.zeros(2), jnp.zeros(2)
    >>> u = mpc.position_control(M, h, K, q, qd, r=jnp.full(2, 0.01),
    ...                          dr=jnp.zeros(2), d=jnp.zeros(2), Hp=14, Ts=2e-3)
    >>> # a sweep over horizons: vmap over Hp only
    >>> us = jax.vmap(lambda hp: mpc.position_control(
    ...     M, h, K, q, qd, jnp.full(2, 0.01), jnp.zeros(2), jnp.zeros(2), hp, 2e-3)
    ... )(jnp.arange(1.0, 30.0))
"""

from jaxmpc.mpc.checks import (HP_MAX, PREDICTORS, SOLVERS, Predictor, check_control_horizon,
                               check_horizon, check_max_horizon, check_sampling_period,
                               check_torque_constant, check_weights, horizon_is_valid)
from jaxmpc.mpc.general import (general_position_control, general_velocity_control,
                                prediction_weights)
from jaxmpc.mpc.laws import (coefficients, position_acceleration, position_control,
                             position_control_preview, position_law, velocity_control,
                             velocity_control_preview)

__all__ = [
    "HP_MAX", "PREDICTORS", "Predictor", "SOLVERS", "check_control_horizon", "check_horizon",
    "check_max_horizon", "check_sampling_period", "check_torque_constant", "check_weights",
    "coefficients", "general_position_control", "general_velocity_control",
    "horizon_is_valid", "position_acceleration", "position_control", "position_control_preview",
    "position_law",
    "prediction_weights",
    "velocity_control", "velocity_control_preview",
]
