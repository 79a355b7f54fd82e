"""Controllers as optax-style pairs of pure functions.

A `Controller` holds `init(obs0, u_hold) -> state` and
`update(state, obs, target) -> (u, state)`. Hyper-parameters (gains, H_p,
weights) are closed over when the controller is built, so building it inside
a vmapped function batches them like any other array (the optax pattern).

The observation carries the measured joints and, when `needs_model` is set,
the model terms at the measurement (computed by the rollout: forward
kinematics first for the robot). The target carries the reference at t_k (for
the PID and the metrics) and at t_{k+1} and beyond (for the MPC laws; timing
per paper-notes item 9).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc import mpc, pid
from jaxmpc.core import linalg

TASKS = ("velocity", "position")
DISTURBANCE_MODES = ("prediction", "parallel")
REFERENCE_MODES = ("linear", "preview")
PREDICTIONS = ("solve", "law")
# The general MPC's linear solve inside closed loops: "block" (unrolled Cholesky pivots, plain
# XLA arithmetic). With "lapack" (cho_factor custom calls) the vmapped closed-loop Jacobian of
# a robot H_c = 2 group (the tuner's rho) hung 4 times in 6 runs on this 2-core CPU, every thread
# in a futex wait and no CPU time used; "block" compiles as fast (99 s for that Jacobian) and
# has not hung in the runs since (four searches, one compare run).
GENERAL_SOLVER = "block"


class Observation(NamedTuple):
    """What the controller sees at t_k.

    Attributes:
      q: (n,) measured joint angles [rad]; qd: (n,) measured rates [rad/s].
      M: (n, n) model inertia [kg m^2]; h_n: (n,) model bias [N m]
        (zeros when the controller does not need the model).
    """

    q: jax.Array
    qd: jax.Array
    M: jax.Array
    h_n: jax.Array


class Target(NamedTuple):
    """The reference around t_k.

    Attributes:
      pos, vel: (n,) theta_ref(t_k) [rad], theta_dot_ref(t_k) [rad/s].
      future_pos, future_vel: (H_max, n) the references at t_{k+1} .. t_{k+H_max}.
    """

    pos: jax.Array
    vel: jax.Array
    future_pos: jax.Array
    future_vel: jax.Array


class Controller(NamedTuple):
    """An `init / update` pair. `needs_model` tells the rollout whether to
    compute forward kinematics and model terms for the observation."""

    init: Callable[[Observation, jax.Array], Any]
    update: Callable[[Any, Observation, Target], tuple[jax.Array, Any]]
    needs_model: bool = True


class MPCParams(NamedTuple):
    """Data (vmappable) hyper-parameters of the predictive controllers.

    Attributes:
      Hp: prediction horizon (scalar; real-valued allowed for the closed forms).
      Q, lam: (n, n) weights of the general formulation (ignored by closed forms).
    """

    Hp: jax.Array
    Q: jax.Array | None = None
    lam: jax.Array | None = None


class MPCState(NamedTuple):
    """Attributes: u_prev (n,) [A]; y_pred (n,) the model's one-step prediction
    of this step's output; par_pos, par_vel (n,) the parallel model's state."""

    u_prev: jax.Array
    y_pred: jax.Array
    par_pos: jax.Array
    par_vel: jax.Array


def _model_acceleration(obs: Observation, K_tau, u) -> jax.Array:
    """a = M^-1 (K_tau u - h_N) [rad/s^2], the frozen-terms model prediction."""
    return linalg.cho_solve(obs.M, K_tau * u - obs.h_n)


def mpc_controller(
    task: str,
    params: MPCParams,
    K_tau: jax.Array,
    u_max: jax.Array,
    Ts: float,
    *,
    disturbance: str = "prediction",
    reference: str = "linear",
    predictor: str = "published",
    Hc: int | None = None,
    prediction: str = "solve",
) -> Controller:
    """The paper's predictive controller around the laws in `jaxmpc.mpc`.

    Args:
      task: "velocity" (eq. 19) or "position" (eq. 30).
      params: MPCParams; with `Hc` set, the general (H_c, lambda) solver is used.
      K_tau: (n,) model torque constants [N m/A] (the diagonal of K_tau).
      u_max: current bound [A]; the output is clipped (not the constrained optimum).
      Ts: control period [s].
      disturbance: d as the one-step prediction error ("prediction", default,
        paper-notes 6a) or against a parallel model ("parallel", 6b; it is
        propagated with the terms at the measured state).
      reference: "linear" extrapolation through dr (the paper) or "preview"
        of the true future reference.
      predictor: "published" r~(n) = r + (n-1) dr (eq. 71) or "eq20" r + n dr.
      Hc: control horizon of the general formulation (static), None for the
        closed forms.
      prediction: how the model's acceleration under the clipped u is found, for
        the next step's d: "solve" M^-1 (K_tau u - h_N) every step (default; under
        vmap a conditional would run both branches anyway), or "law" the law's own
        acceleration unless the clip acted, solving only then (`lax.cond`: one
        robot, the latency path `jaxmpc.realtime`; the linear position law (30)
        only, whose acceleration `mpc.position_law` returns with u).
    """
    if task not in TASKS:
        raise ValueError(f"task: got {task!r}; expected one of {TASKS}")
    if disturbance not in DISTURBANCE_MODES:
        raise ValueError(f"disturbance: got {disturbance!r}; expected one of {DISTURBANCE_MODES}")
    if reference not in REFERENCE_MODES:
        raise ValueError(f"reference: got {reference!r}; expected one of {REFERENCE_MODES}")
    if Hc is not None and reference == "preview":
        raise ValueError("reference: 'preview' is available for the closed forms only (Hc = None)")
    if prediction not in PREDICTIONS:
        raise ValueError(f"prediction: got {prediction!r}; expected one of {PREDICTIONS}")
    if prediction == "law" and (task, reference, Hc) != ("position", "linear", None):
        raise ValueError("prediction: 'law' needs the linear position law (30): task "
                         f"'position', reference 'linear', Hc None; got {task!r}, "
                         f"{reference!r}, {Hc!r}")
    K = jnp.diag(K_tau * jnp.ones_like(K_tau))
    velocity = task == "velocity"

    def output(obs: Observation) -> jax.Array:
        return obs.qd if velocity else obs.q

    def init(obs: Observation, u_hold: jax.Array) -> MPCState:
        u_hold = u_hold + jnp.zeros_like(obs.q)
        return MPCState(u_hold, output(obs), obs.q, obs.qd)

    def law(obs: Observation, target: Target, d, u_prev) -> jax.Array:
        r_pos, r_vel = target.future_pos[0], target.future_vel[0]
        dr = r_pos - target.pos
        if Hc is not None:
            if velocity:
                return mpc.general_velocity_control(
                    obs.M, obs.h_n, K, obs.qd, r_vel, d, u_prev, params.Hp, Hc, params.Q,
                    params.lam, Ts, Hp_max=target.future_pos.shape[0], solver=GENERAL_SOLVER)
            return mpc.general_position_control(
                obs.M, obs.h_n, K, obs.q, obs.qd, r_pos, dr, d, u_prev, params.Hp, Hc, params.Q,
                params.lam, Ts, Hp_max=target.future_pos.shape[0], solver=GENERAL_SOLVER)
        if reference == "preview":
            if velocity:
                return mpc.velocity_control_preview(
                    obs.M, obs.h_n, K, obs.qd, target.future_vel, d, params.Hp, Ts)
            return mpc.position_control_preview(
                obs.M, obs.h_n, K, obs.q, obs.qd, target.future_pos, d, params.Hp, Ts)
        if velocity:
            return mpc.velocity_control(obs.M, obs.h_n, K, obs.qd, r_vel, d, params.Hp, Ts)
        return mpc.position_control(obs.M, obs.h_n, K, obs.q, obs.qd, r_pos, dr, d, params.Hp, Ts,
                                    predictor=predictor)

    def clipped_law(obs: Observation, target: Target, d, u_prev):
        """(u (n,) [A] clipped, a (n,) [rad/s^2] the model's acceleration under u)."""
        if prediction == "solve":
            u = jnp.clip(law(obs, target, d, u_prev), -u_max, u_max)
            return u, _model_acceleration(obs, K_tau, u)
        r_pos = target.future_pos[0]
        u_law, a_law = mpc.position_law(obs.M, obs.h_n, K, obs.q, obs.qd, r_pos,
                                        r_pos - target.pos, d, params.Hp, Ts,
                                        predictor=predictor)
        u = jnp.clip(u_law, -u_max, u_max)
        a = jax.lax.cond(jnp.any(u != u_law), lambda: _model_acceleration(obs, K_tau, u),
                         lambda: a_law)
        return u, a

    def update(state: MPCState, obs: Observation, target: Target):
        y = output(obs)
        d = y - (state.y_pred if disturbance == "prediction" else
                 (state.par_vel if velocity else state.par_pos))
        u, a = clipped_law(obs, target, d, state.u_prev)
        y_pred = obs.qd + a * Ts if velocity else obs.q + obs.qd * Ts + 0.5 * a * Ts**2
        par_pos = state.par_pos + state.par_vel * Ts + 0.5 * a * Ts**2
        par_vel = state.par_vel + a * Ts
        return u, MPCState(u, y_pred, par_pos, par_vel)

    return Controller(init, update, needs_model=True)


def pid_controller(
    task: str,
    gains: pid.PIDGains,
    u_max: jax.Array,
    Ts: float,
    *,
    derivative: str = "measurement",
    anti_windup: str = "clamp",
) -> Controller:
    """A per-joint PID on theta (task "position") or theta_dot ("velocity"),
    comparing the measurement at t_k with the reference at t_k."""
    if task not in TASKS:
        raise ValueError(f"task: got {task!r}; expected one of {TASKS}")
    pid.check_modes(derivative, anti_windup)
    velocity = task == "velocity"

    def signals(obs: Observation, target: Target):
        y = obs.qd if velocity else obs.q
        r = target.vel if velocity else target.pos
        return r - y, y

    def init(obs: Observation, u_hold: jax.Array) -> pid.PIDState:
        # At rest on the reference: the first error is zero.
        y = obs.qd if velocity else obs.q
        return pid.init(jnp.zeros_like(y), y, u_hold, derivative)

    def update(state: pid.PIDState, obs: Observation, target: Target):
        error, y = signals(obs, target)
        return pid.update(gains, state, error, y, Ts, u_max, derivative, anti_windup)

    return Controller(init, update, needs_model=False)
