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

from __future__ import annotations

import operator
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy import linalg as jsl

from jaxmpc import linalg
from jaxmpc.params import is_concrete

HP_MAX = 64
"""Default static maximum horizon of the masked (general and preview) laws."""

_PREDICTORS = ("published", "eq20")
_SOLVERS = ("lapack", "block")

Predictor = Literal["published", "eq20"]


# ------------------------------------------------------------------ checks


def _values(x) -> np.ndarray | None:
    """x as a float64 numpy array, or None when it is traced (cannot be checked)."""
    if not is_concrete(x):
        return None
    try:
        return np.asarray(x, dtype=np.float64)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _first_bad(arr: np.ndarray, bad: np.ndarray):
    return arr.reshape(-1)[np.argmax(bad.reshape(-1))].item()


def check_max_horizon(Hp_max, name: str = "Hp_max") -> int:
    """Validates the static maximum horizon; returns it as a Python int.

    Raises:
      ValueError: unless `Hp_max` is an integer >= 1.
    """
    try:
        value = operator.index(Hp_max)
    except TypeError:
        raise ValueError(
            f"{name}: got {Hp_max!r}; expected a static Python int >= 1 (it fixes array shapes)"
        ) from None
    if value < 1:
        raise ValueError(f"{name}: got {value}; expected an integer >= 1")
    return value


def check_horizon(Hp, name: str = "Hp", Hp_max: int | None = None) -> None:
    """Validates a prediction horizon before tracing.

    H_p may be an integer or (for the closed forms) a real number, and may be
    batched (any shape): every entry is checked. Nothing is raised when `Hp` is
    traced; see `horizon_is_valid` for the in-graph flag.

    Args:
      Hp: horizon [samples], any shape.
      name: the argument's name, for the message.
      Hp_max: upper bound (the static maximum of a masked law), or None.
    Raises:
      ValueError: naming `name` and the allowed range, when some entry is not
        finite, is < 1 or is > Hp_max.
    """
    arr = _values(Hp)
    if arr is None:
        return
    hi = np.inf if Hp_max is None else Hp_max
    bad = ~np.isfinite(arr) | (arr < 1) | (arr > hi)
    if np.any(bad):
        rng = f"[1, {Hp_max}]" if Hp_max is not None else "[1, inf)"
        extra = f" (the static maximum horizon Hp_max={Hp_max})" if Hp_max is not None else ""
        raise ValueError(
            f"{name}: got {_first_bad(arr, bad)!r}; expected a finite prediction horizon in "
            f"{rng}{extra}"
        )


def check_control_horizon(Hc, Hp=None, name: str = "Hc") -> int:
    """Validates the control horizon H_c (static) against H_p; returns int(Hc).

    Args:
      Hc: control horizon [samples], a Python int (it fixes array shapes).
      Hp: the prediction horizon (any shape), or None. Only checked when concrete.
    Raises:
      ValueError: unless Hc is an int >= 1 and Hc <= floor(Hp) for every entry of
        a concrete Hp.
    """
    try:
        value = operator.index(Hc)
    except TypeError:
        raise ValueError(
            f"{name}: got {Hc!r}; expected a static Python int >= 1 (it fixes array shapes; "
            "mark it static under jit)"
        ) from None
    if value < 1:
        raise ValueError(f"{name}: got {value}; expected a control horizon >= 1")
    arr = None if Hp is None else _values(Hp)
    if arr is not None and arr.size and np.any(np.floor(arr) < value):
        raise ValueError(
            f"{name}: got {value}; expected 1 <= {name} <= Hp, but Hp = "
            f"{_first_bad(arr, np.floor(arr) < value)!r}"
        )
    return value


def check_sampling_period(Ts, name: str = "Ts") -> None:
    """Raises ValueError when a concrete sampling period [s] is not finite and > 0."""
    arr = _values(Ts)
    if arr is None:
        return
    bad = ~np.isfinite(arr) | (arr <= 0)
    if np.any(bad):
        raise ValueError(
            f"{name}: got {_first_bad(arr, bad)!r}; expected a finite sampling period in "
            "(0, inf) s"
        )


def check_torque_constant(K_tau, name: str = "K_tau") -> None:
    """Checks a concrete K_tau (..., n, n) [N m/A]: square, diagonal, invertible.

    Raises:
      ValueError: naming `name`, when it is not square, has a non-zero
        off-diagonal entry (the laws only use the diagonal), or has a zero or
        non-finite diagonal entry (singular).
    """
    shape = jnp.shape(K_tau)
    if len(shape) < 2 or shape[-1] != shape[-2]:
        raise ValueError(f"{name}: got shape {shape}; expected a square (n, n) diagonal matrix")
    arr = _values(K_tau)
    if arr is None:
        return
    diag = np.diagonal(arr, axis1=-2, axis2=-1)
    bad = ~np.isfinite(diag) | (diag == 0)
    if np.any(bad):
        raise ValueError(
            f"{name}: singular: diagonal entry {_first_bad(diag, bad)!r}; expected finite, "
            "non-zero torque constants on the diagonal [N m/A]"
        )
    off = arr * (1 - np.eye(shape[-1]))
    if np.any(off != 0):
        raise ValueError(
            f"{name}: has off-diagonal entries (max |.| = {np.max(np.abs(off)):g}); expected a "
            "diagonal matrix (the laws divide by its diagonal)"
        )


def check_weights(Q, lam, names: tuple[str, str] = ("Q", "lam")) -> None:
    """Checks concrete weights of the general MPC: Q (..., n, n) symmetric
    positive definite, lam (..., n, n) symmetric positive semi-definite.

    Raises:
      ValueError: naming the offending argument.
    """
    for x, name, strict in ((Q, names[0], True), (lam, names[1], False)):
        shape = jnp.shape(x)
        if len(shape) < 2 or shape[-1] != shape[-2]:
            raise ValueError(f"{name}: got shape {shape}; expected a square (n, n) matrix")
        arr = _values(x)
        if arr is None:
            continue
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: has non-finite entries")
        sym = 0.5 * (arr + np.swapaxes(arr, -1, -2))
        scale = max(np.max(np.abs(arr)), np.finfo(np.float64).tiny)
        if np.max(np.abs(arr - sym)) > 1e-6 * scale:
            raise ValueError(f"{name}: expected a symmetric matrix")
        low = np.min(np.linalg.eigvalsh(sym))
        if (strict and low <= 0) or (not strict and low < -1e-9 * scale):
            kind = "positive definite" if strict else "positive semi-definite"
            raise ValueError(f"{name}: smallest eigenvalue {low:g}; expected {kind}")


def _check_predictor(predictor) -> None:
    if predictor not in _PREDICTORS:
        raise ValueError(f"predictor: got {predictor!r}; expected one of {_PREDICTORS}")


def _check_vector_shapes(n: int, **vectors) -> None:
    for name, v in vectors.items():
        if v is not None and jnp.shape(v) != (n,):
            raise ValueError(f"{name}: got shape {jnp.shape(v)}; expected ({n},) for n={n} joints")


def _check_model(M, h_n, K_tau) -> int:
    shape = jnp.shape(M)
    if len(shape) != 2 or shape[0] != shape[1]:
        raise ValueError(f"M: got shape {shape}; expected a square (n, n) inertia matrix")
    n = shape[0]
    if jnp.shape(K_tau) != (n, n):
        raise ValueError(f"K_tau: got shape {jnp.shape(K_tau)}; expected ({n}, {n})")
    _check_vector_shapes(n, h_n=h_n)
    check_torque_constant(K_tau)
    return n


def _check_r_future(r_future, n: int, Hp, Hp_max: int | None = None) -> int:
    shape = jnp.shape(r_future)
    if len(shape) != 2 or shape[1] != n or shape[0] < 1:
        raise ValueError(f"r_future: got shape {shape}; expected (Hp_max, {n})")
    if Hp_max is not None and shape[0] != Hp_max:
        raise ValueError(
            f"r_future: got {shape[0]} rows; expected Hp_max = {Hp_max} rows (r_future[n-1] is "
            "the reference n samples ahead)"
        )
    check_horizon(Hp, Hp_max=shape[0])
    return shape[0]


def horizon_is_valid(Hp, Hc: int = 1, Hp_max: int | None = None) -> jax.Array:
    """In-graph flag: True where Hc <= floor(Hp) (so Hp >= 1) and Hp <= Hp_max.

    Use it inside a jitted or vmapped sweep, where the laws cannot raise: they
    clip a traced horizon into its valid range (finite output), and this flag
    tells which variants were invalid. Works on any shape.
    """
    Hp = jnp.asarray(Hp)
    ok = jnp.isfinite(Hp) & (jnp.floor(Hp) >= max(int(Hc), 1))
    if Hp_max is not None:
        ok = ok & (Hp <= Hp_max)
    return ok


# ----------------------------------------------------------------- helpers


def _float_dtype(*xs):
    dt = jnp.result_type(*xs)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(float)
    return dt


def _clip_horizon(Hp, dtype, lo: float = 1.0, hi: float | None = None):
    """Hp as `dtype`, clipped into [lo, hi] with jnp.where (full gradient at the bounds)."""
    Hp = jnp.asarray(Hp, dtype)
    Hp = jnp.where(Hp < lo, jnp.asarray(lo, dtype), Hp)
    if hi is not None:
        Hp = jnp.where(Hp > hi, jnp.asarray(hi, dtype), Hp)
    return Hp


def _currents(M, h_n, K_tau, accel):
    """u = K_tau^-1 (h_N + M a) [A] for a diagonal K_tau."""
    return (h_n + M @ accel) / jnp.diagonal(K_tau)


def _clip_current(u, u_max):
    if u_max is None:
        return u
    return jnp.clip(u, -u_max, u_max)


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
    Hp = jnp.asarray(Hp, _float_dtype(Hp))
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
    n = _check_model(M, h_n, K_tau)
    _check_vector_shapes(n, qd=qd, r=r, d=d)
    check_horizon(Hp)
    check_sampling_period(Ts)
    dtype = _float_dtype(M, h_n, qd, r, d)
    Hp = _clip_horizon(Hp, dtype)
    accel_ts = -3 * (qd - r + d) / (1 + 2 * Hp)  # a T_s [rad/s]
    return _currents(M, h_n, K_tau, accel_ts / Ts)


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
    _check_predictor(predictor)
    n = _check_model(M, h_n, K_tau)
    _check_vector_shapes(n, q=q, qd=qd, r=r, dr=dr, d=d)
    check_horizon(Hp)
    check_sampling_period(Ts)
    dtype = _float_dtype(M, h_n, q, qd, r, dr, d)
    P1, P2, P3 = coefficients(_clip_horizon(Hp, dtype))
    c_dr = P3 if predictor == "published" else -P2
    accel_ts2 = -2 * (P2 * qd * Ts + q - r + c_dr * dr + d) / P1  # a T_s^2 [rad]
    return _currents(M, h_n, K_tau, accel_ts2 / (Ts * Ts))


# ------------------------------------------------------------------- preview


def _horizon_mask(Hp, Hp_max: int, dtype, lo: int = 1):
    """(n (Hp_max,) = 1..Hp_max, mask (Hp_max,) = [n <= clip(Hp, lo, Hp_max)])."""
    steps = jnp.arange(1, Hp_max + 1, dtype=dtype)
    Hp = _clip_horizon(Hp, dtype, lo=float(lo), hi=float(Hp_max))
    return steps, (steps <= Hp).astype(dtype)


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
    n = _check_model(M, h_n, K_tau)
    _check_vector_shapes(n, qd=qd, d=d)
    Hp_max = _check_r_future(r_future, n, Hp)
    check_sampling_period(Ts)
    dtype = _float_dtype(M, h_n, qd, r_future, d)
    steps, mask = _horizon_mask(Hp, Hp_max, dtype)
    e0 = qd - r_future + d  # (Hp_max, n)
    w1 = mask * steps
    accel_ts = -(w1 @ e0) / jnp.sum(w1 * steps)
    return _currents(M, h_n, K_tau, accel_ts / Ts)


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
    n = _check_model(M, h_n, K_tau)
    _check_vector_shapes(n, q=q, qd=qd, d=d)
    Hp_max = _check_r_future(r_future, n, Hp)
    check_sampling_period(Ts)
    dtype = _float_dtype(M, h_n, q, qd, r_future, d)
    steps, mask = _horizon_mask(Hp, Hp_max, dtype)
    e0 = q + steps[:, None] * (qd * Ts) - r_future + d  # (Hp_max, n)
    w2 = mask * steps * steps
    accel_ts2 = -2 * (w2 @ e0) / jnp.sum(w2 * steps * steps)
    return _currents(M, h_n, K_tau, accel_ts2 / (Ts * Ts))


# ------------------------------------------------------- general formulation


def prediction_weights(order: int, Hc: int, Hp_max: int) -> np.ndarray:
    """Causal prediction weights W (Hp_max, Hc) of the general MPC (static numpy).

    With x_m = a_m T_s^order the scaled acceleration of input u_m (u_j = u_Hc
    for j >= Hc), the forced response n samples ahead is sum_m W[n-1, m-1] x_m:
      order 1 (velocity): sum_{j<=n} a_j T_s, so W[n, m] = [m <= n] for m < Hc
        and W[n, Hc] = max(n - Hc + 1, 0);
      order 2 (position): sum_{j<=n} (n - j + 1/2) a_j T_s^2, so
        W[n, m] = (n - m + 1/2) [m <= n] for m < Hc and
        W[n, Hc] = max(n - Hc + 1, 0)^2 / 2.
    With Hc = 1: W[n] = n (velocity) and n^2 / 2 (position).
    """
    n = np.arange(1, Hp_max + 1, dtype=np.float64)[:, None]
    m = np.arange(1, Hc + 1, dtype=np.float64)[None, :]
    tail = np.maximum(n - Hc + 1, 0.0)
    if order == 1:
        W = (m <= n).astype(np.float64)
        W[:, -1:] = tail
    elif order == 2:
        W = np.where(m <= n, n - m + 0.5, 0.0)
        W[:, -1:] = tail * tail / 2
    else:
        raise ValueError(f"order: got {order!r}; expected 1 (velocity) or 2 (position)")
    return W


def _difference_gram(Hc: int) -> np.ndarray:
    """D^T D (Hc, Hc) for D the first difference (Delta u_1 = u_1 - u_prev, ...)."""
    D = np.eye(Hc) - np.eye(Hc, k=-1)
    return D.T @ D


def _first_block_solve(H, g, n: int, Hc: int):
    """x_1 (n,) of H x = g for SPD H (n Hc, n Hc), by block elimination.

    Eliminates the blocks Hc, Hc-1, ..., 2 onto the first one (symmetric block
    Gaussian elimination: each pivot block is an SPD Schur complement) and
    solves only for x_1, so there is no back substitution. Every pivot solve
    is an unrolled n x n Cholesky (`jaxmpc.linalg.cho_solve`) with a matrix
    right-hand side, which XLA fuses and vectorises under vmap.
    """
    for j in reversed(range(1, Hc)):
        lo, hi = j * n, (j + 1) * n
        rhs = jnp.concatenate([H[lo:hi, :lo], g[lo:hi, None]], axis=1)  # (n, j n + 1)
        X = linalg.cho_solve(H[lo:hi, lo:hi], rhs)
        coupling = H[:lo, lo:hi]  # (j n, n)
        H = H[:lo, :lo] - coupling @ X[:, :lo]
        g = g[:lo] - coupling @ X[:, lo]
    return linalg.cho_solve(H, g)


def _spd_solve_first(H, g, n: int, Hc: int, solver: str):
    """First block x_1 (n,) of the solution of H x = g, H SPD (n Hc, n Hc).

    The system is Jacobi-scaled first (unit diagonal), which removes the scale
    difference between the tracking and the input-rate terms.
    """
    s = 1 / jnp.sqrt(jnp.diagonal(H))
    Hs = H * s[:, None] * s[None, :]
    if solver == "block":
        y = _first_block_solve(Hs, g * s, n, Hc)
    else:
        y = jsl.cho_solve(jsl.cho_factor(Hs, lower=True), g * s)[:n]
    return y * s[:n]


def _general(M, h_n, K_tau, c, u_prev, mask, Hc, Q, lam, Ts, order, solver):
    """Shared solver: c (Hp_max, n) free-response error, mask (Hp_max,)."""
    n = M.shape[0]
    dtype = c.dtype
    W = jnp.asarray(prediction_weights(order, Hc, c.shape[0]), dtype) * mask[:, None]
    Q = 0.5 * (Q + Q.T)
    lam = 0.5 * (lam + lam.T)
    k = jnp.diagonal(K_tau)
    B = M / (k[:, None] * Ts**order)  # u_m = K^-1 h + B x_m [A per rad or rad/s]
    R = B.T @ lam @ B
    H = jnp.kron(W.T @ W, Q) + jnp.kron(jnp.asarray(_difference_gram(Hc), dtype), R)
    g = -((W.T @ c) @ Q.T)  # (Hc, n)
    g = g.at[0].add(-(B.T @ (lam @ (h_n / k - u_prev))))
    x1 = _spd_solve_first(H, g.reshape(Hc * n), n, Hc, solver)
    return _currents(M, h_n, K_tau, x1 / Ts**order)


def _general_common(M, h_n, K_tau, u_prev, Hp, Hc, Q, lam, Ts, Hp_max, r_future, solver):
    if solver not in _SOLVERS:
        raise ValueError(f"solver: got {solver!r}; expected one of {_SOLVERS}")
    n = _check_model(M, h_n, K_tau)
    _check_vector_shapes(n, u_prev=u_prev)
    if jnp.shape(Q) != (n, n) or jnp.shape(lam) != (n, n):
        raise ValueError(
            f"Q, lam: got shapes {jnp.shape(Q)}, {jnp.shape(lam)}; expected ({n}, {n}) each "
            "(use w * jnp.eye(n) for a scalar weight)"
        )
    check_weights(Q, lam)
    if r_future is not None:
        Hp_max = jnp.shape(r_future)[0] if Hp_max is None else Hp_max
    Hp_max = check_max_horizon(HP_MAX if Hp_max is None else Hp_max)
    check_horizon(Hp, Hp_max=Hp_max)
    Hc = check_control_horizon(Hc, Hp)
    if Hc > Hp_max:
        raise ValueError(f"Hc: got {Hc}; expected 1 <= Hc <= Hp_max = {Hp_max}")
    check_sampling_period(Ts)
    if r_future is not None:
        _check_r_future(r_future, n, Hp, Hp_max)
    return n, Hc, Hp_max


def general_velocity_control(
    M, h_n, K_tau, qd, r, d, u_prev, Hp, Hc: int, Q, lam, Ts, *,
    Hp_max: int | None = None, u_max=None, r_future=None,
    solver: Literal["lapack", "block"] = "lapack",
) -> jax.Array:
    """General predictive velocity control (10)-(16), causal prediction.

    Decision variables u_1..u_Hc (u_j = u_Hc for j >= Hc), accelerations
    a_j = M^-1 (K_tau u_j - h_N) (model frozen over the horizon), prediction
    qd_{k+n} = qd + sum_{j<=n} a_j T_s (paper-notes item 5), and cost
        J = sum_{n=1}^{H_p} e_n^T Q e_n + sum_{m=1}^{H_c} du_m^T lam du_m,
        e_n = qd_{k+n} - (r~(n) - d),  du_1 = u_1 - u_prev, du_m = u_m - u_{m-1},
    with r~(n) = r (eq. (3)) or the preview r_future[n - 1].

    The unknowns are the scaled accelerations x_m = a_m T_s, so that
    u_m = K_tau^-1 (h_N + M x_m / T_s) and M is never inverted; the
    (n Hc, n Hc) normal equations
        [(W^T W) (x) Q + (D^T D) (x) B^T lam B] x = -(W^T (x) Q) c - e_1 (x) B^T lam (K^-1 h_N - u_prev)
    (W = `prediction_weights`, masked to n <= H_p; B = K_tau^-1 M / T_s; D the
    first difference) are Jacobi-scaled (unit diagonal) and solved by a
    Cholesky factorisation; no iterative optimiser. Returns u_1.

    With lam = 0 the answer does not depend on Q (any SPD Q), and with also
    H_c = 1 it is eq. (19) exactly (to rounding).

    Args:
      M, h_n, K_tau, qd, r, d: as in `velocity_control`.
      u_prev: (n,) input applied at the previous step [A].
      Hp: prediction horizon [samples], may be traced; masked up to the static
        `Hp_max`. A real H_p acts as floor(H_p). 1 <= Hc <= H_p <= Hp_max.
      Hc: control horizon (static Python int).
      Q: (n, n) SPD output weight [1/(rad/s)^2]; lam: (n, n) symmetric PSD input
        rate weight [1/A^2].
      Ts: sampling period [s].
      Hp_max: static maximum horizon (default `HP_MAX` = 64, or r_future's rows).
      u_max: optional current bound [A] (scalar or (n,)): the output is clipped
        to [-u_max, u_max]. Clipping is NOT the constrained optimum.
      r_future: optional (Hp_max, n) future velocity reference [rad/s]; then `r`
        is ignored.
      solver: "lapack" (default: one jax.scipy cho_factor of the whole
        system; compiles in ~2 s) or "block" (block elimination onto u_1 with
        unrolled n x n Cholesky pivots from `jaxmpc.linalg`; about 2x faster
        per instance under a large vmap at Hc = 1, no faster at Hc = 3, and its
        compile time grows quickly with Hc: ~8 s at n = 6, Hc = 3).
    Returns:
      u_1: (n,) motor currents [A].
    """
    n, Hc, Hp_max = _general_common(M, h_n, K_tau, u_prev, Hp, Hc, Q, lam, Ts, Hp_max, r_future,
                                    solver)
    _check_vector_shapes(n, qd=qd, d=d, r=None if r_future is not None else r)
    dtype = _float_dtype(M, h_n, qd, d, u_prev, Q, lam, r if r_future is None else r_future)
    _, mask = _horizon_mask(Hp, Hp_max, dtype, lo=Hc)
    target = (jnp.broadcast_to(r, (Hp_max, n)) if r_future is None else r_future) - d
    c = jnp.asarray(qd - target, dtype)
    u = _general(M, h_n, K_tau, c, u_prev, mask, Hc, Q, lam, Ts, 1, solver)
    return _clip_current(u, u_max)


def general_position_control(
    M, h_n, K_tau, q, qd, r, dr, d, u_prev, Hp, Hc: int, Q, lam, Ts, *,
    Hp_max: int | None = None, u_max=None, r_future=None, predictor: Predictor = "published",
    solver: Literal["lapack", "block"] = "lapack",
) -> jax.Array:
    """General predictive position control (23)-(27), causal prediction.

    As `general_velocity_control`, with the position prediction
        q_{k+n} = q + n qd T_s + sum_{j<=n} (n - j + 1/2) a_j T_s^2
    (the exact integral of a piecewise-constant acceleration; all a_j equal
    gives (n^2/2) a T_s^2), cost
        J = sum_{n=1}^{H_p} e_n^T Q e_n + sum_{m=1}^{H_c} du_m^T lam du_m,
        e_n = q_{k+n} - (r~(n) - d),
    r~(n) = r + (n - 1) dr (published (71)), r + n dr (`predictor="eq20"`) or
    the preview r_future[n - 1]. Unknowns x_m = a_m T_s^2 [rad],
    B = K_tau^-1 M / T_s^2. With lam = 0 the answer does not depend on Q, and
    with also H_c = 1 it is eq. (30) exactly (to rounding).

    Args:
      M, h_n, K_tau, q, qd, r, dr, d: as in `position_control`.
      u_prev: (n,) input applied at the previous step [A].
      Hp, Hc, Ts, Hp_max, u_max, solver: as in `general_velocity_control`.
      Q: (n, n) SPD output weight [1/rad^2]; lam: (n, n) symmetric PSD [1/A^2].
      r_future: optional (Hp_max, n) future position reference [rad]; then r,
        dr and `predictor` are ignored.
      predictor: "published" or "eq20" (static).
    Returns:
      u_1: (n,) motor currents [A].
    """
    _check_predictor(predictor)
    n, Hc, Hp_max = _general_common(M, h_n, K_tau, u_prev, Hp, Hc, Q, lam, Ts, Hp_max, r_future,
                                    solver)
    vecs = dict(q=q, qd=qd, d=d)
    if r_future is None:
        vecs.update(r=r, dr=dr)
    _check_vector_shapes(n, **vecs)
    dtype = _float_dtype(M, h_n, q, qd, d, u_prev, Q, lam,
                         *((r, dr) if r_future is None else (r_future,)))
    steps, mask = _horizon_mask(Hp, Hp_max, dtype, lo=Hc)
    if r_future is None:
        lead = steps - 1 if predictor == "published" else steps
        r_future = r + lead[:, None] * dr
    c = jnp.asarray(q + steps[:, None] * (qd * Ts) - (r_future - d), dtype)
    u = _general(M, h_n, K_tau, c, u_prev, mask, Hc, Q, lam, Ts, 2, solver)
    return _clip_current(u, u_max)


__all__ = [
    "HP_MAX",
    "check_control_horizon",
    "check_horizon",
    "check_max_horizon",
    "check_sampling_period",
    "check_torque_constant",
    "check_weights",
    "coefficients",
    "general_position_control",
    "general_velocity_control",
    "horizon_is_valid",
    "position_control",
    "position_control_preview",
    "prediction_weights",
    "velocity_control",
    "velocity_control_preview",
]
