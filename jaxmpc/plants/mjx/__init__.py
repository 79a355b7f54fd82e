"""MuJoCo MJX backend: the pendulum and the cable robot as MuJoCo models.

The same parameter pytrees that drive the hand-written plants
(`jaxmpc.pendulum.PendulumParams`, `jaxmpc.cable_robot.CableRobotParams`)
generate MJCF text, a compiled `mujoco.MjModel` (for MuJoCo C and export) and
an `mjx.Model` (for JAX). The MJX plants follow the plant contract:

    step(plant_params, state, torque, dt) -> state
    joints(plant_params, state) -> (theta (n,) [rad], theta_dot (n,) [rad/s])

so a rollout written for the hand-written plants runs unchanged.

Design: `plant_params` IS the physical parameter pytree of the hand-written
plant (not an `mjx.Model`). `pendulum_step` / `cable_robot_step` compile the
default model once per MuJoCo timestep (dt / p.substeps; cached) and, on every
call, map the (possibly traced, vmapped or differentiated) parameters onto the
model fields that depend on them with `pendulum_with_params` /
`cable_robot_with_params` (`model.replace(...)`, a handful of array writes).
A batch of variants is therefore a batch of parameter pytrees with a leading
axis, exactly as for the hand-written plants, and nothing in a sweep needs to
know which backend runs (`rollout_plant(cfg)` serves `jaxmpc.rollout`). Only
what fixes array shapes or constraint rows is decided at build time: the
timestep, the substep count (p.substeps, static, as in the hand-written
plants), and (pendulum) the presence of the friction constraint row.

Integrator: `rk4_step`, MuJoCo C 4.0.1's RK4 written on `mjx.forward` (it
matches `mujoco.mj_step` to rounding). It is 4th order for the free joint's
orientation, as is the hand-written plant's RK-Munthe-Kaas step; MJX 3.17's
own `mjx.step` is only 2nd order there (available with use_mjx_step=True).

Pendulum model
--------------
One hinge about +y at the world origin. The link's centre of mass sits at
(0, 0, -l_c) in the link frame, so q = 0 hangs down, a positive torque
increases q, and gravity (along -z) gives the restoring torque
-m g l_c sin(q), as in `jaxmpc.pendulum`. Body inertia about the CoM is
I_pivot - m l_c^2 (all three principal moments; only the one about the hinge
matters), joint armature = rotor inertia, joint damping = viscous friction,
joint frictionloss = Coulomb friction. One `motor` actuator with gear 1
(ctrl = torque [N m]).

Coulomb friction differs on purpose. MuJoCo's `frictionloss` is dry friction
solved as a (soft) constraint: it sticks at rest and saturates at F_c; the
hand-written plant uses the smooth F_c tanh(qd / v_c). With F_c = 0 both are the
same ODE, integrated by the same RK4 at the same step.

Cable-robot model (the cable choice)
------------------------------------
A free body (`freejoint`) with the end-effector's mass and principal inertia
(CoM at the body origin, principal axes = body axes); six world sites at b_i
and six body sites at a'_i; six spatial tendons b_i -> a_i, each with
`armature` = I_p / r^2 and `damping` = K_nu / r^2; six `motor` actuators on the
tendons with gear 1/r and ctrl = motor torque [N m].

This is the issue's model verbatim, and it is exact: it needs no equality
constraint. The hand-written plant has no pulley state of its own. Its cables
are rigid and inextensible, so each pulley angle is a function of the pose,
theta_i = rho_i(x) / r, and the system has six DOF (the pose), with the pulley
inertia reflected as K^T I_p K. A MuJoCo spatial tendon is exactly such a
length coordinate, rho_i(q), with Jacobian J_i = d rho_i / dq = r K_i:
  * tendon armature a adds J^T a J = K^T (a r^2) K to M, and the bias
    J^T a Jdot qdot = K^T I_p Kdot xdot (MJX `tendon_armature`, `tendon_bias`);
    a = I_p / r^2 is the pulley inertia in cable coordinates;
  * tendon damping c adds -J^T c rhodot = -K^T (c r^2) thetadot, so
    c = K_nu / r^2;
  * a motor on the tendon with gear g applies the tendon force g ctrl, i.e.
    J^T g ctrl = K^T (g r) ctrl; g = 1/r turns ctrl into motor torque tau, the
    generalized force K^T tau of the hand-written plant.
Sign: a positive tau is a positive force along the tendon *length*: it pays
cable out (theta grows). Holding the load needs negative (winding) torque; the
tension is t = -(tendon force) = -tau / r at rest (plus pulley inertia and
friction terms in motion). Cable "tension" can go negative (push) in both
models: neither is unilateral. Set no tendon `range`/`limited`: a MuJoCo
tendon limit would add a unilateral constraint that the hand-written plant
does not have.

The alternative (six pulley hinge joints with armature I_p, tied to the
spatial tendons by `<equality><tendon>`, supported by MJX 3.17) models the same
physics with 12 DOF, 6 soft constraint rows (solref/solimp, i.e. slightly
elastic cables) and a constraint solve per stage. It is slower and less exact,
so it is not used.

Remaining differences from `jaxmpc.cable_robot` (measured in the tests over
1 s open loop at h = 1 ms: position 3e-14 m, quaternion 9e-13, pulley angles
1e-11 rad; closed loop with quantised encoders: the same currents):
  * The same rigid-cable ODE (Newton-Euler with reflected pulley inertia vs
    MuJoCo's tendon armature; equal to rounding) under two variants of the
    same 4th-order integrator (RK4 with dexp^-1 to third order; the
    hand-written plant rotates in world axes, q = exp(phi) q0, MuJoCo in
    body axes, q = q0 exp(phi)); they differ by truncation error, O(h^4).
  * MuJoCo's free-joint velocity is [CoM velocity (world), omega (body
    axes)]; the hand-written twist has omega in world axes. `joints`,
    `cable_robot_initial_state` and `cable_robot_pose` convert.
  * Both keep the gyroscopic term omega x I omega (MuJoCo always does);
    `CableRobotParams.gyroscopic = 0` has no MJX counterpart.
  * Cable tensions are derived quantities in both (`cable_robot_tensions`).

Control input: the contract's `step` takes motor torque, hence gear 1/r
(robot) and 1 (pendulum). The issue's current-driven actuator (gear K_m / r,
ctrl = current [A], ctrlrange = +-current_limit) is what `export_mjcf` writes
by default, for use outside jaxmpc; `*_mjcf(p, control="current")` builds it.

Layout: `mjcf` (MJCF text and compiled models), `model` (parameters -> model
fields), `integrator` (RK4 on `mjx.forward`, cached default models), `plant` (the
contract), `export` (files).

Example:
    >>> import dataclasses, jax, jax.numpy as jnp
    >>> from jaxmpc import cable_robot
    >>> from jaxmpc.plants import mjx as mjx_plants
    >>> p, traj = cable_robot.default_params(), cable_robot.default_trajectory()
    >>> plant = mjx_plants.cable_robot_plant()
    >>> s = plant.initial_state(p, traj)
    >>> hold = cable_robot.bias(p, s.qpos[:3], s.qpos[3:], jnp.zeros(6))  # < 0: winding
    >>> s = jax.jit(plant.step, static_argnums=3)(p, s, hold, 2e-3)
    >>> theta, theta_dot = plant.joints(p, s)
    >>> masses = jnp.array([0.5, 0.6, 0.7])  # a batch of payloads: vmap the parameters
    >>> batch = jax.vmap(lambda m: plant.step(dataclasses.replace(p, mass=m), s, hold, 2e-3))(masses)
"""

from jaxmpc.plants.mjx.export import export_mjcf
from jaxmpc.plants.mjx.integrator import MjxState, mjx_step, rk4_step, substep_count
from jaxmpc.plants.mjx.mjcf import (MIN_FRICTIONLOSS, Control, cable_robot_mjcf, cable_robot_model,
                                    pendulum_mjcf, pendulum_model)
from jaxmpc.plants.mjx.model import cable_robot_with_params, pendulum_with_params
from jaxmpc.plants.mjx.plant import (cable_robot_initial_state, cable_robot_joints,
                                     cable_robot_plant, cable_robot_pose, cable_robot_step,
                                     cable_robot_tensions, contract_plant, pendulum_initial_state,
                                     pendulum_joints, pendulum_plant, pendulum_step)

__all__ = [
    "MIN_FRICTIONLOSS", "Control", "MjxState", "cable_robot_initial_state", "cable_robot_joints",
    "cable_robot_mjcf", "cable_robot_model", "cable_robot_plant", "cable_robot_pose",
    "cable_robot_step", "cable_robot_tensions", "cable_robot_with_params", "contract_plant",
    "export_mjcf", "mjx_step", "pendulum_initial_state", "pendulum_joints", "pendulum_mjcf",
    "pendulum_model", "pendulum_plant", "pendulum_step", "pendulum_with_params", "rk4_step",
    "substep_count",
]
