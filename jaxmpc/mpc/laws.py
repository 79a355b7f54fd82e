"""The closed-form laws (19) and (30)-(33), and their reference-preview forms."""

from __future__ import annotations


import jax
import jax.numpy as jnp

from jaxmpc.mpc.checks import (Predictor, check_horizon, check_model, check_predictor,
                               check_r_future, check_sampling_period, check_vector_shapes)
from jaxmpc.mpc.common import clip_horizon, currents, float_dtype, horizon_mask


# --------------------------------------------------------------- closed form


def coefficients(Hp) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The horizon coefficients P1, P2, P3 of the position law, eqs. (31)-(33).

        P1 = (3 H_p^2 + 3 H_p - 1) / 5          = sum n^4 / sum n^2
        P2 = 3 H_p (H_p + 1) / (2 (2 H_p + 1))  = sum n^3 / sum n^2
        P3 = 1 - P2 = (-3 H_p^2 + H_p + 2) / (4 H_p + 2)
    (sums over n = 1..H_p). Eq. (31) is used, not the appendix's (77), which has
    a "+1" typo and is the reciprocal (paper-notes item 1). At H_p = 1:
    (1, 1, 0).

    Args:
      Hp: prediction horizon [samples], any shape; real values allowed (the
        rational functions are smooth for H_p > 0.27), differentiable.
    Returns:
      (P1, P2, P3), each with the shape of Hp (float dtype).
    """
    Hp = jnp.asarray(Hp, float_dtype(Hp))
    P1 = (3 * Hp * Hp + 3 * Hp - 1) / 5
    P2 = 3 * Hp * (Hp + 1) / (2 * (2 * Hp + 1))
    return P1, P2, 1 - P2


def velocity_control(M, h_n, K_tau, qd, r, d, Hp, Ts, *, r_future=None) -> jax.Array:
    """Closed-form predictive velocity control, eq. (19).

        u = K_tau^-1 ( h_N - 3 M (qd - r + d) / ((1 + 2 H_p) T_s) )

    the exact minimiser over u of J = sum_{n=1}^{H_p} |F(n)|^2,
    F(n) = qd + n M^-1 (K_tau u - h_N) T_s - (r - d) (eqs. (17)-(18)).

    Args:
      M: (n, n) joint-space inertia [kg m^2], SPD.
      h_n: (n,) h + V qd + g [N m].
      K_tau: (n, n) diagonal current-to-torque matrix [N m/A] (only its
        diagonal is used).
      qd: (n,) measured joint velocity [rad/s].
      r: (n,) velocity reference, held constant over the horizon (eq. (3))
        [rad/s]; r = thetadot_ref(t_{k+1}) for a known trajectory.
      d: (n,) output disturbance estimate (measured minus model) [rad/s].
      Hp: prediction horizon [samples], scalar; real values allowed, differentiable.
      Ts: sampling period [s].
      r_future: optional (Hp_max, n) future reference; when given, `r` is
        ignored and `velocity_control_preview` is used.
    Returns:
      u: (n,) motor currents [A].
    """
    if r_future is not None:
        return velocity_control_preview(M, h_n, K_tau, qd, r_future, d, Hp, Ts)
    n = check_model(M, h_n, K_tau)
    check_vector_shapes(n, qd=qd, r=r, d=d)
    check_horizon(Hp)
    check_sampling_period(Ts)
    dtype = float_dtype(M, h_n, qd, r, d)
    Hp = clip_horizon(Hp, dtype)
    accel_ts = -3 * (qd - r + d) / (1 + 2 * Hp)  # a T_s [rad/s]
    return currents(M, h_n, K_tau, accel_ts / Ts)


def position_control(
    M, h_n, K_tau, q, qd, r, dr, d, Hp, Ts, *, predictor: Predictor = "published", r_future=None
) -> jax.Array:
    """Closed-form predictive position control, eqs. (30)-(33).

        u = K_tau^-1 ( h_N - 2 M (P2 qd T_s + q - r + c dr + d) / (P1 T_s^2) )

    with c = P3 (default, the published law, predictor (71)
    r~(n) = r + (n - 1) dr) or c = -P2 (`predictor="eq20"`, r~(n) = r + n dr).
    It is the exact minimiser over u of J = sum_{n=1}^{H_p} |s(n)|^2,
    s(n) = q + n qd T_s + (n^2/2) M^-1 (K_tau u - h_N) T_s^2 - (r~(n) - d).

    The two predictors differ by one sample: under (71) the law puts q_{k+1}
    on r, so feed r = theta_ref(t_{k+1}), dr = theta_ref(t_{k+1}) - theta_ref(t_k)
    (paper-notes item 9); under (20) r~(1) = r + dr.

    Args:
      M: (n, n) joint-space inertia [kg m^2], SPD.
      h_n: (n,) h + V qd + g [N m].
      K_tau: (n, n) diagonal current-to-torque matrix [N m/A].
      q: (n,) measured joint position [rad]; qd: (n,) velocity [rad/s].
      r: (n,) position reference [rad]; dr: (n,) r(k) - r(k-1) [rad].
      d: (n,) output disturbance estimate [rad].
      Hp: prediction horizon [samples], scalar; real values allowed, differentiable.
      Ts: sampling period [s].
      predictor: "published" (71) or "eq20" (static).
      r_future: optional (Hp_max, n) true future reference r~(n) =
        r_future[n - 1] [rad]; when given, r, dr and `predictor` are ignored and
        `position_control_preview` is used.
    Returns:
      u: (n,) motor currents [A].
    """
    if r_future is not None:
        return position_control_preview(M, h_n, K_tau, q, qd, r_future, d, Hp, Ts)
    return position_law(M, h_n, K_tau, q, qd, r, dr, d, Hp, Ts, predictor=predictor)[0]


def position_law(M, h_n, K_tau, q, qd, r, dr, d, Hp, Ts, *,
                 predictor: Predictor = "published") -> tuple[jax.Array, jax.Array]:
    """Law (30) with the acceleration it asks of the model: (u (n,) [A], a (n,)
    [rad/s^2]), u = K_tau^-1 (h_N + M a), arguments as in `position_control` (which is
    this law's u). Unless u is clipped afterwards, a is the model's own prediction
    M^-1 (K_tau u - h_N) of u, so a caller that wants it needs no solve
    (`control.mpc_controller(..., prediction="law")`)."""
    check_predictor(predictor)
    n = check_model(M, h_n, K_tau)
    check_vector_shapes(n, q=q, qd=qd, r=r, dr=dr, d=d)  # against M's n joints
    dtype = float_dtype(M, h_n, q, qd, r, dr, d)
    q, qd, r, dr, d = (jnp.asarray(x, dtype) for x in (q, qd, r, dr, d))
    a = position_acceleration(q, qd, r, dr, d, Hp, Ts, predictor=predictor)
    return currents(M, h_n, K_tau, a), a


def position_acceleration(q, qd, r, dr, d, Hp, Ts, *,
                          predictor: Predictor = "published") -> jax.Array:
    """The joint acceleration a [rad/s^2] that law (30) asks of the model, before
    `position_control` maps it to u = K_tau^-1 (h_N + M a): the minimiser of J over
    a, which needs no model terms (`position_law` returns it with u).

    Args: q, qd, r, dr, d, Hp, Ts, predictor as in `position_control`.
    Returns:
      a: (n,) [rad/s^2].
    """
    check_predictor(predictor)
    if jnp.ndim(q) != 1:
        raise ValueError(f"q: got shape {jnp.shape(q)}; expected (n,), one angle a joint")
    check_vector_shapes(jnp.shape(q)[0], q=q, qd=qd, r=r, dr=dr, d=d)
    check_horizon(Hp)
    check_sampling_period(Ts)
    dtype = float_dtype(q, qd, r, dr, d)
    P1, P2, P3 = coefficients(clip_horizon(Hp, dtype))
    c_dr = P3 if predictor == "published" else -P2
    accel_ts2 = -2 * (P2 * qd * Ts + q - r + c_dr * dr + d) / P1  # a T_s^2 [rad]
    return accel_ts2 / (Ts * Ts)


# ------------------------------------------------------------------- preview




def velocity_control_preview(M, h_n, K_tau, qd, r_future, d, Hp, Ts) -> jax.Array:
    """Velocity law (17) with a known future reference r~(n) = r_future[n - 1].

    Minimising J = sum_{n=1}^{H_p} |e0(n) + n a T_s|^2, e0(n) = qd - r~(n) + d,
    over a gives
        a T_s = - sum_n n e0(n) / sum_n n^2,   u = K_tau^-1 (h_N + M a).
    For a constant r~(n) = r this is eq. (19) (sum n / sum n^2 = 3/(2H_p + 1)).

    Args:
      M, h_n, K_tau, qd, d: as in `velocity_control`.
      r_future: (Hp_max, n) velocity reference n samples ahead [rad/s]:
        r_future[n - 1] = thetadot_ref(t_{k+n}); rows beyond H_p are ignored.
      Hp: horizon [samples], 1 <= H_p <= Hp_max; a real H_p acts as floor(H_p)
        (the mask n <= H_p; no gradient with respect to H_p).
      Ts: sampling period [s].
    Returns:
      u: (n,) motor currents [A].
    """
    n = check_model(M, h_n, K_tau)
    check_vector_shapes(n, qd=qd, d=d)
    Hp_max = check_r_future(r_future, n, Hp)
    check_sampling_period(Ts)
    dtype = float_dtype(M, h_n, qd, r_future, d)
    steps, mask = horizon_mask(Hp, Hp_max, dtype)
    e0 = qd - r_future + d  # (Hp_max, n)
    w1 = mask * steps
    accel_ts = -(w1 @ e0) / jnp.sum(w1 * steps)
    return currents(M, h_n, K_tau, accel_ts / Ts)


def position_control_preview(M, h_n, K_tau, q, qd, r_future, d, Hp, Ts) -> jax.Array:
    """Position law (28) with a known future reference r~(n) = r_future[n - 1].

    Minimising J = sum_{n=1}^{H_p} |e0(n) + (n^2/2) a T_s^2|^2,
    e0(n) = q + n qd T_s - r~(n) + d, over a gives
        a T_s^2 = -2 sum_n n^2 e0(n) / sum_n n^4,   u = K_tau^-1 (h_N + M a).
    For a linear reference r~(n) = r + (n - 1) dr this is eq. (30)
    (sum n^3 / sum n^4 = P2/P1, sum n^2 / sum n^4 = 1/P1).

    Args:
      M, h_n, K_tau, q, qd, d: as in `position_control`.
      r_future: (Hp_max, n) position reference n samples ahead [rad]:
        r_future[n - 1] = theta_ref(t_{k+n}); rows beyond H_p are ignored.
      Hp: horizon [samples], 1 <= H_p <= Hp_max; a real H_p acts as floor(H_p).
      Ts: sampling period [s].
    Returns:
      u: (n,) motor currents [A].
    """
    n = check_model(M, h_n, K_tau)
    check_vector_shapes(n, q=q, qd=qd, d=d)
    Hp_max = check_r_future(r_future, n, Hp)
    check_sampling_period(Ts)
    dtype = float_dtype(M, h_n, q, qd, r_future, d)
    steps, mask = horizon_mask(Hp, Hp_max, dtype)
    e0 = q + steps[:, None] * (qd * Ts) - r_future + d  # (Hp_max, n)
    w2 = mask * steps * steps
    accel_ts2 = -2 * (w2 @ e0) / jnp.sum(w2 * steps * steps)
    return currents(M, h_n, K_tau, accel_ts2 / (Ts * Ts))
