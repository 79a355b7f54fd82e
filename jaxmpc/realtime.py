"""A deployable controller step: generated C++ through ctypes, or AOT-compiled XLA.

For a real robot at 500 Hz, the control step must run in well under 2 ms,
every time. `jax.jit(f)(x)` pays for a cache lookup, pytree handling and
argument checks on every call (about 8 us on one core, more for many
arguments). `compiled_position_step` compiles the whole position-MPC step
once, ahead of time (`jax.jit(f).lower(args).compile()`), with its state in
ONE flat float array, so each call is one call of the compiled executable
with two arrays in and two out. `native_position_step` goes further: the same
step printed as C++ (`jaxmpc.core.ckernel`) and called through ctypes, no JAX
on the call path (7.8 us against the AOT step's 42.8 us on a slow VM here).

One call does (paper eq. (30), paper-notes 6a and 9):
  encoder angles theta (6,) [rad] -> backward-difference rate (T_s)
  -> forward kinematics (Newton, warm-started at the last pose)
  -> model terms (M, h_N) -> d = theta - the model's last prediction
  -> position law (30) with H_p -> clip to +-current_limit
  -> the model's prediction of the next theta (for the next d).

Example (the loop a 500 Hz driver runs):
    >>> from jaxmpc import cable_robot, realtime
    >>> p = cable_robot.default_params()
    >>> step, state = realtime.native_position_step(p, Hp=14, start=[0.0, 0.0, 0.4])
    >>> # every 2 ms: theta from the encoders, r = theta_ref(t_{k+1}), dr = r - theta_ref(t_k)
    >>> u, state = step(state, np.concatenate([theta, r, dr]))   # u (6,) [A]
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot, control
from jaxmpc.core import ckernel

N = cable_robot.N_CABLES
# Layout of the flat controller state (float vector):
#   [0:3] the FK's warm start position [m], [3:7] quaternion (the last estimate
#   advanced by its twist: `cable_robot.model_from_joints`), [7:13] last encoder
#   angles [rad], [13:19] last current u [A], [19:25] predicted theta [rad].
STATE_SIZE = 25


def position_step_fn(p: cable_robot.CableRobotParams, Hp, Ts: float | None = None,
                     fk_iterations: int = cable_robot.CLOSED_LOOP_FK_ITERATIONS,
                     impl: str = "array") -> Callable:
    """The pure step `f(state (25,), inputs (18,)) -> (u (6,) [A], state (25,))`.

    inputs = [theta (6,) measured angles [rad], r (6,) = theta_ref(t_{k+1})
    [rad], dr (6,) = theta_ref(t_{k+1}) - theta_ref(t_k) [rad]].
    `p` is the controller's model; Hp its horizon (data, may be real);
    Ts the period [s] (default 1 / p.servo_rate_hz). impl: "array" (the jnp
    array FK and model terms: fewest XLA ops, the lowest latency for ONE robot)
    or "unrolled" (the scalar kernels: fastest batched, slower alone).
    """
    if impl not in ("array", "unrolled"):
        raise ValueError(f"impl: got {impl!r}; expected 'array' or 'unrolled'")
    Ts = float(1.0 / p.servo_rate_hz) if Ts is None else float(Ts)
    K_tau = p.torque_constant * jnp.ones(N, jnp.result_type(p.mass))
    # The closed loop's own controller (jaxmpc.control), predicting with the law's
    # acceleration unless the clip acted: one robot, so the 6x6 solve is a real branch.
    ctrl = control.mpc_controller("position", control.MPCParams(Hp), K_tau, p.current_limit,
                                  Ts, prediction="law")

    def step(state, inputs):
        pos, quat, last, u_prev, y_pred = (state[0:3], state[3:7], state[7:13],
                                           state[13:19], state[19:25])
        theta, r, dr = inputs[0:6], inputs[6:12], inputs[12:18]
        theta_dot = (theta - last) / Ts
        M, h, (pos, quat), _ = cable_robot.model_from_joints(
            p, theta, theta_dot, (pos, quat), Ts, fk_iterations, reference=impl == "array")
        zero = jnp.zeros_like(theta)  # the rates and the parallel model: unused by (30)
        # theta_ref(t_k) = r - dr: the law reads dr back as r - that (to r's rounding).
        target = control.Target(r - dr, zero, r[None], zero[None])
        u, ctrl_state = ctrl.update(control.MPCState(u_prev, y_pred, zero, zero),
                                    control.Observation(theta, theta_dot, M, h), target)
        return u, jnp.concatenate([pos, quat, theta, u, ctrl_state.y_pred])

    return step


def initial_state(p: cable_robot.CableRobotParams, start, quat=(1.0, 0.0, 0.0, 0.0),
                  u_hold=None) -> jax.Array:
    """The flat state (25,) at rest at a pose: theta from the IK, u = the
    holding current (default: the model's static one), prediction = theta."""
    dtype = jnp.result_type(p.mass)
    start, quat = jnp.asarray(start, dtype), jnp.asarray(quat, dtype)
    theta = cable_robot.inverse_kinematics(p, start, quat)
    if u_hold is None:
        u_hold = cable_robot.bias(p, start, quat, jnp.zeros(N, dtype)) / p.torque_constant
    u_hold = jnp.broadcast_to(jnp.asarray(u_hold, dtype), (N,))
    return jnp.concatenate([start, quat, theta, u_hold, theta])


def compiled_position_step(p: cable_robot.CableRobotParams, Hp, start, Ts: float | None = None,
                           fk_iterations: int = cable_robot.CLOSED_LOOP_FK_ITERATIONS,
                           device=None, impl: str = "array"):
    """AOT-compiles `position_step_fn` for one robot; returns (step, state0).

    `step(state, inputs)` is a `jax.stages.Compiled`: no tracing, no jit cache
    lookup per call. Pass `device` (e.g. `jax.devices("cpu")[0]`) to pin it;
    for the lowest latency run the process on one core with
    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1".
    """
    state0 = initial_state(p, start)
    inputs0 = jnp.zeros(3 * N, state0.dtype)
    if device is not None:
        state0, inputs0 = jax.device_put((state0, inputs0), device)
    hp = jnp.asarray(Hp, state0.dtype)
    fn = position_step_fn(p, hp, Ts, fk_iterations, impl)
    return jax.jit(fn).lower(state0, inputs0).compile(), state0


class NativeStep:
    """The position step as generated C++ called through ctypes (`native_position_step`):
    `u, state = step(state, inputs)`, numpy arrays in and out, no JAX on the call path."""

    def __init__(self, kernel: ckernel.Native):
        self.kernel = kernel

    def __call__(self, state, inputs) -> tuple[np.ndarray, np.ndarray]:
        out = self.kernel(state, inputs)
        return out[:N], out[N:]


def native_position_step(p: cable_robot.CableRobotParams, Hp: float, start,
                         Ts: float | None = None,
                         fk_iterations: int = cable_robot.CLOSED_LOOP_FK_ITERATIONS):
    """`position_step_fn` (impl "unrolled") printed as straight-line C++ and compiled
    (`jaxmpc.core.ckernel`, one robot, no SIMD lanes); returns (step, state0 numpy).

    The same arithmetic as the AOT step of impl "unrolled" (tested equal in float64),
    with `p` and `Hp` compiled in as constants: a new model or horizon builds a new
    library (cached). Needs a C++17 compiler (`ckernel.compiler`), no XLA headers; the
    dtype is p's.
    """
    if ckernel.compiler() is None:
        raise RuntimeError("native_position_step: needs a C++ compiler (g++, or set $CXX); "
                           "without one use compiled_position_step")
    fn = position_step_fn(p, float(Hp), Ts, fk_iterations, impl="unrolled")

    def one(state, inputs):  # (STATE_SIZE, 1), (3N, 1) -> (N + STATE_SIZE, 1)
        u, new = fn(state[:, 0], inputs[:, 0])
        return jnp.concatenate([u, new])[:, None]

    state0 = np.asarray(initial_state(p, start))
    return NativeStep(ckernel.Native(one, (STATE_SIZE, 3 * N), state0.dtype)), state0
