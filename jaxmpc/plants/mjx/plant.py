"""The MJX pendulum and cable robot behind the one plant contract (`base.Plant`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from jaxmpc.core.quaternions import identity_quaternion, quat_normalize, quat_to_rotation
from jaxmpc.plants import cable_robot
from jaxmpc.plants.base import Plant
from jaxmpc.plants.cable_robot import N_CABLES, CableRobotParams
from jaxmpc.plants.mjx.integrator import MjxState, contract_step, make_step
from jaxmpc.plants.mjx.model import cable_robot_with_params, pendulum_with_params
from jaxmpc.plants.pendulum import PendulumParams


# ---------------------------------------------------------------- pendulum


def pendulum_initial_state(p: PendulumParams, q=0.0, qd=0.0) -> MjxState:
    """State with angle q [rad] and velocity qd [rad/s] (scalars or (1,))."""
    dtype = jnp.result_type(p.mass)
    as1 = lambda x: jnp.reshape(jnp.asarray(x, dtype), (1,))  # noqa: E731
    return MjxState(as1(q), as1(qd), jnp.zeros(1, dtype))


def pendulum_joints(p: PendulumParams, state: MjxState) -> tuple[jax.Array, jax.Array]:
    """(q (1,) [rad], qd (1,) [rad/s])."""
    del p
    return state.qpos, state.qvel


def pendulum_step(p: PendulumParams, state: MjxState, torque: jax.Array, dt) -> MjxState:
    """Advances the MJX pendulum by dt [s] under a constant torque (1,) [N m].

    The plant contract, as `jaxmpc.pendulum.step`: p.substeps MuJoCo RK4
    steps of dt / p.substeps. `dt` must be a Python float. The model is
    compiled once per timestep from the default parameters (cached) and
    every physical field is then taken from `p` (`pendulum_with_params`), so
    `p` may be traced, vmapped or differentiated.
    """
    return contract_step("pendulum", pendulum_with_params, p, state, torque, dt)


def _no_tension(p, state: MjxState, torque: jax.Array) -> jax.Array:
    return jnp.full((N_CABLES,), jnp.inf, state.qpos.dtype)


def pendulum_plant(model: mjx.Model | None = None, use_mjx_step: bool = False) -> Plant:
    """The MJX pendulum behind the plant contract.

    `initial_state(p, experiment)` hangs still. Each `step` runs p.substeps MuJoCo
    steps, as the hand-written plant does.

    Args:
      model: step this compiled mjx.Model instead (from `pendulum_model`;
        `step`'s dt must then be a whole multiple of its timestep).
      use_mjx_step: with `model`, integrate with MJX's own `mjx.step`
        instead of `rk4_step` (identical for a hinge).
    """
    step = pendulum_step if model is None else make_step(model, pendulum_with_params, use_mjx_step)
    return Plant(lambda p, experiment: pendulum_initial_state(p), step, pendulum_joints,
                 _no_tension)


# -------------------------------------------------------------- cable robot


def cable_robot_initial_state(
    p: CableRobotParams, position, quat, velocity=0.0, angular_velocity=0.0,
) -> MjxState:
    """State from a pose and twist, in the hand-written plant's conventions.

    Args:
      position: (3,) CoM [m]; quat: (4,) [w, x, y, z] (normalised here);
      velocity: (3,) [m/s]; angular_velocity: (3,) WORLD axes [rad/s]
      (converted to MuJoCo's body-axes free-joint velocity).
    """
    dtype = jnp.result_type(p.mass)
    as3 = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (3,))  # noqa: E731
    q = quat_normalize(jnp.asarray(quat, dtype))
    omega_body = quat_to_rotation(q).T @ as3(angular_velocity)
    return MjxState(
        jnp.concatenate([as3(position), q]),
        jnp.concatenate([as3(velocity), omega_body]),
        jnp.zeros(6, dtype),
    )


def cable_robot_pose(state: MjxState) -> cable_robot.CableRobotState:
    """The MJX state as a hand-written `CableRobotState` (world-axes twist)."""
    quat = state.qpos[3:7]
    omega = quat_to_rotation(quat) @ state.qvel[3:6]
    return cable_robot.CableRobotState(state.qpos[:3], quat, state.qvel[:3], omega)


def cable_robot_joints(p: CableRobotParams, state: MjxState) -> tuple[jax.Array, jax.Array]:
    """(theta (6,) [rad], theta_dot (6,) [rad/s]) = (rho / r, rhodot / r).

    rho is the spatial tendon's length, a straight segment b_i -> a_i, so it is
    computed in closed form from the pose (equal to MuJoCo's `ten_length`;
    tested) rather than by a kinematics pass.
    """
    return cable_robot.joints(p, cable_robot_pose(state))


def cable_robot_step(p: CableRobotParams, state: MjxState, torque: jax.Array, dt) -> MjxState:
    """Advances the MJX robot by dt [s] under constant motor torques (6,) [N m].

    The plant contract, as `jaxmpc.cable_robot.step` (p.substeps MuJoCo RK4
    steps of dt / p.substeps; dt a Python float; see `pendulum_step` for the
    cached model and the traced parameters).
    """
    return contract_step("cable_robot", cable_robot_with_params, p, state, torque, dt)


def cable_robot_tensions(p: CableRobotParams, state: MjxState, torque: jax.Array) -> jax.Array:
    """Cable tensions (6,) [N] (positive = taut) under motor torques (6,) [N m].

    A MuJoCo tendon is a massless length coordinate, so the tension is
    derived: from each pulley's balance (I_p/r^2) rhoddot = tau/r + t -
    (K_nu/r^2) rhodot, the same expression as `jaxmpc.cable_robot.cable_tensions`,
    evaluated on the MJX state (whose accelerations equal the hand-written
    plant's to rounding; tests/test_mjx.py). Computing it analytically avoids
    an extra `mjx.forward` per control step.
    """
    return cable_robot.cable_tensions(p, cable_robot_pose(state), torque)


def cable_robot_plant(model: mjx.Model | None = None, use_mjx_step: bool = False) -> Plant:
    """The MJX cable robot behind the plant contract (arguments as `pendulum_plant`;
    `use_mjx_step` makes the orientation 2nd order, see `rk4_step`).
    `initial_state(p, trajectory)` rests at the trajectory's start, identity orientation."""
    step = (cable_robot_step if model is None
            else make_step(model, cable_robot_with_params, use_mjx_step))

    def rest(p, traj):
        return cable_robot_initial_state(p, traj.start, identity_quaternion(p.mass.dtype))

    return Plant(rest, step, cable_robot_joints, cable_robot_tensions)


def contract_plant(name: str) -> Plant:
    """The default MJX plant called `name` ("pendulum" or "cable_robot")."""
    return {"pendulum": pendulum_plant, "cable_robot": cable_robot_plant}[name]()
