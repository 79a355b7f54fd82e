"""Reference trajectories, sampled at the control instants t_k = k T_s.

* `quintic`: the paper's point-to-point move, zero velocity and acceleration at
  both ends (s = 10 tau^3 - 15 tau^4 + 6 tau^5).
* `velocity_steps`: the pendulum's piecewise-constant speed sequence (Fig. 2),
  and its integral for position tracking.
* `robot_joint_reference`: the robot's joint-space position and velocity
  references through the IKP and K = J^-1 (theta_dot = K xdot), for the
  model's geometry (what the controller believes).

Every function returns samples for k = 0..n_samples-1 as arrays with a leading
time axis, so a rollout can slice r(k), r(k+1) and, for reference preview, the
future r(k+1..k+H).

Timing (paper-notes item 9): a PID at step k compares the measurement with
theta_ref(t_k); the MPC laws are fed r = theta_ref(t_{k+1}) and
dr = theta_ref(t_{k+1}) - theta_ref(t_k) (`jaxmpc.rollout.target_at`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc.plants import cable_robot


class JointReference(NamedTuple):
    """Joint-space reference samples.

    Attributes:
      pos: (T, n) theta_ref(t_k) [rad].
      vel: (T, n) theta_dot_ref(t_k) [rad/s].
    """

    pos: jax.Array
    vel: jax.Array


def quintic(t: jax.Array, duration) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Normalised quintic s(t), s'(t) [1/s], s''(t) [1/s^2]; held at 0 / 1 outside [0, T]."""
    tau = jnp.clip(t / duration, 0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    inside = (t >= 0) & (t <= duration)
    ds = jnp.where(inside, 30 * tau**2 * (1 - tau) ** 2 / duration, 0.0)
    dds = jnp.where(inside, 60 * tau * (1 - tau) * (1 - 2 * tau) / duration**2, 0.0)
    return s, ds, dds


def sample_times(n_samples: int, Ts) -> jax.Array:
    """t_k = k Ts for k = 0..n_samples-1 [s]."""
    return jnp.arange(n_samples) * Ts


def velocity_steps(steps: jax.Array, step_duration, n_samples: int, Ts) -> JointReference:
    """Piecewise-constant speeds (k,) [rad/s], each held `step_duration` [s]; the
    position reference is their exact integral from 0. Held at the last step."""
    t = sample_times(n_samples, Ts)
    idx = jnp.clip(jnp.floor(t / step_duration).astype(jnp.int32), 0, steps.shape[0] - 1)
    vel = steps[idx]
    starts = jnp.concatenate([jnp.zeros(1, steps.dtype), jnp.cumsum(steps[:-1] * step_duration)])
    pos = starts[idx] + vel * (t - idx * step_duration)
    return JointReference(pos[:, None], vel[:, None])


def robot_pose_reference(traj: cable_robot.Trajectory, t: jax.Array):
    """Cartesian reference at times t (T,): positions (T, 3) [m], velocities
    (T, 3) [m/s]; the orientation is the identity throughout."""
    s, ds, _ = quintic(t, traj.duration)
    delta = traj.end - traj.start
    return traj.start + s[:, None] * delta, ds[:, None] * delta


def robot_joint_reference(
    p: cable_robot.CableRobotParams, traj: cable_robot.Trajectory, n_samples: int, Ts
) -> JointReference:
    """theta_ref(t_k) = IKP(pose_ref(t_k)), theta_dot_ref = K(pose) xdot_ref,
    for k = 0..n_samples-1, with the geometry in `p` (6 joints)."""
    t = sample_times(n_samples, Ts)
    pos, vel = robot_pose_reference(traj, t)
    quat = jnp.array([1.0, 0.0, 0.0, 0.0], pos.dtype)

    def joint(c, v):
        K = cable_robot.inverse_jacobian(p, c, quat)
        return cable_robot.inverse_kinematics(p, c, quat), K @ jnp.concatenate([v, jnp.zeros_like(v)])

    theta, theta_dot = jax.vmap(joint)(pos, vel)
    return JointReference(theta, theta_dot)
