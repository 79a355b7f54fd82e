"""Discrete per-joint PID for position or velocity tracking (the paper's baseline).

u_k = Kp e_k + I_k + Kd D_k, clipped to +-u_max, with
  e_k = r(t_k) - y_k                     (y = theta or theta_dot, by task)
  I_k = I_{k-1} + Ki e_k Ts              (in amperes, so it can be preloaded
                                          with the holding current)
  D_k = (tau_f D_{k-1} + Ts raw_k) / (tau_f + Ts)   first-order filter, tau_f >= 0
  raw_k = (e_k - e_{k-1}) / Ts           derivative on error, or
        = -(y_k - y_{k-1}) / Ts          derivative on measurement.
Anti-windup: "clamp" stops integrating while the output is saturated and the
error drives it further; "back_calculation" bleeds the integrator by
Kb (u_sat - u_raw) Ts. A PD is the same controller with Ki = 0 (its integrator
then holds the preload as a constant feedforward).

Gains are arrays, so they can be vmapped and differentiated; the modes are
static strings.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.core.pytree import is_concrete

DERIVATIVE_MODES = ("error", "measurement")
ANTI_WINDUP_MODES = ("clamp", "back_calculation", "none")


class PIDGains(NamedTuple):
    """PID gains, each scalar or (n,).

    Attributes:
      kp: proportional [A/rad] (position) or [A s/rad] (velocity).
      ki: integral [A/(rad s)] or [A/rad].
      kd: derivative [A s/rad] or [A s^2/rad].
      tau_f: derivative filter time constant [s]; 0 disables the filter.
      kb: back-calculation gain [1/s] (used with anti_windup="back_calculation").
    """

    kp: jax.Array
    ki: jax.Array
    kd: jax.Array
    tau_f: jax.Array = 0.0
    kb: jax.Array = 0.0


class PIDState(NamedTuple):
    """Attributes: integral (n,) [A]; deriv (n,) filtered derivative; last (n,)
    previous error or measurement (by derivative mode)."""

    integral: jax.Array
    deriv: jax.Array
    last: jax.Array


def check_gains(gains: PIDGains) -> None:
    """Raises ValueError for negative or non-finite concrete gains."""
    for name, value in gains._asdict().items():
        if is_concrete(value):
            arr = np.asarray(value, dtype=np.float64)
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ValueError(f"pid gains.{name}: got {value!r}; expected finite values >= 0")


def check_modes(derivative: str, anti_windup: str) -> None:
    if derivative not in DERIVATIVE_MODES:
        raise ValueError(f"pid derivative: got {derivative!r}; expected one of {DERIVATIVE_MODES}")
    if anti_windup not in ANTI_WINDUP_MODES:
        raise ValueError(f"pid anti_windup: got {anti_windup!r}; expected one of {ANTI_WINDUP_MODES}")


def init(error0: jax.Array, y0: jax.Array, u_hold: jax.Array, derivative: str = "measurement") -> PIDState:
    """PID state in its steady holding state: integrator preloaded with u_hold [A]."""
    last = error0 if derivative == "error" else y0
    return PIDState(jnp.asarray(u_hold) + jnp.zeros_like(y0), jnp.zeros_like(y0), last)


def update(
    gains: PIDGains,
    state: PIDState,
    error: jax.Array,
    y: jax.Array,
    Ts,
    u_max,
    derivative: str = "measurement",
    anti_windup: str = "clamp",
) -> tuple[jax.Array, PIDState]:
    """One PID step.

    Args:
      gains: PIDGains.
      state: PIDState.
      error: (n,) r(t_k) - y_k.
      y: (n,) the measurement y_k (for derivative on measurement).
      Ts: sample period [s]; u_max: output bound [A] (scalar or (n,)).
    Returns:
      u (n,) [A] after saturation, new state.
    """
    raw = (error - state.last) / Ts if derivative == "error" else -(y - state.last) / Ts
    deriv = (gains.tau_f * state.deriv + Ts * raw) / (gains.tau_f + Ts)
    integral = state.integral + gains.ki * error * Ts
    u_raw = gains.kp * error + integral + gains.kd * deriv
    u = jnp.clip(u_raw, -u_max, u_max)
    if anti_windup == "clamp":
        winding_up = (u != u_raw) & (jnp.sign(error) == jnp.sign(u_raw))
        integral = jnp.where(winding_up, state.integral, integral)
    elif anti_windup == "back_calculation":
        integral = integral + gains.kb * (u - u_raw) * Ts
    last = error if derivative == "error" else y
    return u, PIDState(integral, deriv, last)
