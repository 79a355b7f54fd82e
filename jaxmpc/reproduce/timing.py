"""Table I: the wall time of one jitted control step for one robot.

The median (and mean) over many calls, float32, called from Python with
`block_until_ready`, after warm-up: PID; PD (the same function with Ki = 0, as the
paper's PD is the PID without its integrator); velocity MPC and position MPC, each
including the forward kinematics (Newton, warm-started) and the model terms
(M, h_N). A trivial jitted call is timed too: it is the dispatch floor under every
number.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import cable_robot, control, pid, references
from jaxmpc.core.pytree import cast
from jaxmpc.core.quaternions import identity_quaternion
from jaxmpc.reproduce.experiments import compile_jit

PAPER_TIMING_US = {"pid": 506.0, "pd": 209.0, "velocity_mpc": None, "position_mpc": 281.0}
"""The paper's Table I [us] (QNX; None: not reported)."""


def time_us(fn, args, calls: int, warmup: int) -> tuple[float, float]:
    """(median, mean) wall time [us] of fn(*args) with block_until_ready."""
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        jax.block_until_ready(fn(*args))
        ts[i] = time.perf_counter_ns() - t0
    return float(np.median(ts) / 1e3), float(np.mean(ts) / 1e3)


def control_step_functions(gains_pos: dict | None = None, Hp_vel: float = 11.0,
                           Hp_pos: float = 14.0, dtype=jnp.float32,
                           fk_iterations: int = cable_robot.CLOSED_LOOP_FK_ITERATIONS):
    """Single-robot, single-step control functions and their arguments.

    Returns {name: (fn, args)} for "pid", "pd", "velocity_mpc" and
    "position_mpc". Each fn is jitted and takes only what changes every step:
    the controller state, the measured joints (q, qd) (6,), the reference
    sample(s) and, for the MPC, the FK warm start. The robot model, the
    gains and H_p are constants of the compiled step, as on a deployed
    controller. The MPC steps run forward kinematics (`fk_iterations` Newton
    iterations from the warm start), the model terms (M, h_N) and
    the law with its disturbance update; the PID and PD steps run
    `pid.update` (PD: Ki = 0). The state is a mid-move sample of the paper's
    trajectory, 1 mrad off the reference.
    """
    p = cast(cable_robot.default_params(), dtype)
    traj = cast(cable_robot.default_trajectory(), dtype)
    Ts = 2e-3
    n = cable_robot.N_CABLES
    ref = references.robot_joint_reference(p, traj, 252, Ts)
    k = 250
    quat = identity_quaternion(dtype)
    q = ref.pos[k] + jnp.asarray(1e-3, dtype)
    qd = ref.vel[k]
    pose = (jnp.asarray(traj.start + 0.5 * (traj.end - traj.start), dtype), quat)
    # r(t_k) and r(t_{k+1}): all the closed-form laws and the PID read.
    target = control.Target(ref.pos[k], ref.vel[k], ref.pos[k + 1:k + 2], ref.vel[k + 1:k + 2])
    zeros_terms = (jnp.zeros((n, n), dtype), jnp.zeros(n, dtype))
    u_hold = jnp.zeros(n, dtype)
    K_tau = p.torque_constant * jnp.ones(n, dtype)
    g = gains_pos or {"kp": 100.0, "ki": 1000.0, "kd": 0.5, "tau_f": 0.0, "kb": 0.0}
    full = lambda v: jnp.asarray(np.broadcast_to(np.asarray(v, np.float64), (n,)), dtype)  # noqa: E731
    out = {}
    for name, ki_zero in (("pid", False), ("pd", True)):
        gains = pid.PIDGains(full(g["kp"]), full(0.0 if ki_zero else g["ki"]), full(g["kd"]),
                             full(g.get("tau_f", 0.0)), full(g.get("kb", 0.0)))
        c = control.pid_controller("position", gains, p.current_limit, Ts)

        def pid_step(state, q_m, qd_m, target, c=c):
            return c.update(state, control.Observation(q_m, qd_m, *zeros_terms), target)

        state = c.init(control.Observation(q, qd, *zeros_terms), u_hold)
        out[name] = (pid_step, (state, q, qd, target))

    for name, task, Hp in (("velocity_mpc", "velocity", Hp_vel),
                           ("position_mpc", "position", Hp_pos)):
        c = control.mpc_controller(task, control.MPCParams(jnp.asarray(Hp, dtype)), K_tau,
                                   p.current_limit, Ts)

        def mpc_step(state, pose, q_m, qd_m, target, c=c):
            M, h, pose, _ = cable_robot.model_from_joints(p, q_m, qd_m, pose, Ts, fk_iterations)
            u, state = c.update(state, control.Observation(q_m, qd_m, M, h), target)
            return u, state, pose

        state = c.init(control.Observation(q, qd, *zeros_terms), u_hold)
        out[name] = (mpc_step, (state, pose, q, qd, target))
    return out


def time_control_steps(calls: int = 3000, warmup: int = 200, gains_pos: dict | None = None,
                       Hp_vel: float = 11.0, Hp_pos: float = 14.0, fast: bool = False) -> list[dict]:
    """Table I on this machine: per-step latency of each controller [us]
    (median and mean over `calls` jitted calls after `warmup` calls)."""
    fns = control_step_functions(gains_pos, Hp_vel, Hp_pos)
    labels = {"pid": "PID", "pd": "PD (PID with Ki = 0)",
              "velocity_mpc": "velocity MPC (FK + model + law 19)",
              "position_mpc": "position MPC (FK + model + law 30)"}
    rows = []
    for name, (fn, args) in fns.items():
        # The full run times jax.jit's C++ dispatch path (the fastest from Python).
        compiled = compile_jit(fn, *args, fast=True) if fast else jax.jit(fn)
        med, mean = time_us(compiled, args, calls, warmup)
        rows.append({"controller": labels[name], "key": name, "median_us": med, "mean_us": mean,
                     "paper_us": PAPER_TIMING_US[name]})
    x = jnp.zeros(6, jnp.float32)
    trivial = compile_jit(lambda x: x + 1, x, fast=True) if fast else jax.jit(lambda x: x + 1)
    med, mean = time_us(trivial, (x,), calls, warmup)
    rows.append({"controller": "trivial jitted call (dispatch floor)", "key": "floor",
                 "median_us": med, "mean_us": mean, "paper_us": None})
    return rows


__all__ = ["PAPER_TIMING_US", "control_step_functions", "time_control_steps", "time_us"]
