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

Example:
    >>> from jaxmpc import cable_robot, params
    >>> from jaxmpc.plants import mjx as mjx_plants
    >>> p = cable_robot.default_params()
    >>> plant = mjx_plants.cable_robot_plant(p)
    >>> s = plant.initial_state(p, [0.0, 0.0, 0.4], [1.0, 0.0, 0.0, 0.0])
    >>> hold = cable_robot.bias(p, s.qpos[:3], s.qpos[3:], jnp.zeros(6))  # < 0: winding
    >>> s = jax.jit(plant.step, static_argnums=3)(plant.params, s, hold, 2e-3)
    >>> theta, theta_dot = plant.joints(plant.params, s)
    >>> masses = jnp.array([0.5, 0.6, 0.7])  # a batch of payloads: vmap the parameters
    >>> batch = jax.vmap(lambda m: plant.step(params.replace(p, mass=m), s, hold, 2e-3))(masses)
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path
from typing import Any, Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxmpc import cable_robot, pendulum
from jaxmpc.cable_robot import N_CABLES, CableRobotParams
from jaxmpc.pendulum import PendulumParams

Control = Literal["torque", "current"]

# Body and site layout of the generated models (checked when compiled).
_LINK = 1  # pendulum link body id
_EE = 1  # cable-robot end-effector body id
_B_SITES = slice(0, N_CABLES)  # world sites b_i come first (world body)
_A_SITES = slice(N_CABLES, 2 * N_CABLES)  # then the end-effector sites a_i

# MuJoCo (C and MJX) solves a frictionloss row whose bound is 0 as an equality
# row, which locks the joint; a present row therefore keeps at least this bound.
MIN_FRICTIONLOSS = 1e-12  # [N m]: 1e-10 of the default F_c, far below any effect tested


class Plant(NamedTuple):
    """A simulated plant behind the plant contract.

    Attributes:
      params: the plant-parameter pytree passed to `step` and `joints`
        (for the MJX plants: the same `PendulumParams` / `CableRobotParams`
        as the hand-written plants; vmap or differentiate it freely).
      initial_state: `(params, ...) -> state` (same arguments as the
        hand-written `initial_state`).
      step: `(params, state, torque (n,) [N m], dt [s]) -> state`; dt must be a
        Python float (it fixes the substep count).
      joints: `(params, state) -> (theta (n,) [rad], theta_dot (n,) [rad/s])`.
    """

    params: Any
    initial_state: Callable
    step: Callable
    joints: Callable


class MjxState(NamedTuple):
    """MJX plant state: the MuJoCo state that persists between steps.

    Attributes:
      qpos: (nq,) generalized positions (pendulum (1,) [rad]; robot (7,):
        CoM position [m] and quaternion [w, x, y, z]).
      qvel: (nv,) generalized velocities (pendulum (1,) [rad/s]; robot (6,):
        CoM velocity in world axes [m/s], angular velocity in BODY axes [rad/s]).
      qacc_warmstart: (nv,) the constraint solver's warm start (MuJoCo keeps it
        between steps; only the pendulum's friction row uses it).
    """

    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array


# ------------------------------------------------------------------ MJCF text


def _f(x) -> str:
    """Shortest float text that round-trips (MJCF is parsed as double)."""
    return repr(float(x))


def _vec(x) -> str:
    return " ".join(_f(v) for v in np.ravel(np.asarray(x, dtype=np.float64)))


def _per_axis(x) -> np.ndarray:
    return np.broadcast_to(np.asarray(x, dtype=np.float64), (N_CABLES,))


def _timestep(p, dt: float | None, substeps: int | None) -> tuple[float, int]:
    dt = 1.0 / float(p.servo_rate_hz) if dt is None else float(dt)
    substeps = int(p.substeps) if substeps is None else int(substeps)
    if dt <= 0 or substeps < 1:
        raise ValueError(f"dt: got {dt}, substeps: got {substeps}; expected dt > 0, substeps >= 1")
    return dt, substeps


def _link_inertia(p: PendulumParams) -> float:
    """Principal moment of the link about its CoM [kg m^2]: I_pivot - m l_c^2.

    A point mass (exactly zero) is nudged to 1e-9 I_pivot, because MuJoCo
    rejects a moving body without rotational inertia."""
    ic = float(p.inertia_pivot) - float(p.mass) * float(p.com_distance) ** 2
    return max(ic, 1e-9 * float(p.inertia_pivot))


def pendulum_mjcf(
    p: PendulumParams,
    dt: float | None = None,
    substeps: int | None = None,
    control: Control = "torque",
) -> str:
    """MJCF text of the pendulum.

    Args:
      p: concrete pendulum parameters.
      dt: control period [s] (default 1 / servo_rate_hz).
      substeps: RK4 steps per control period (default p.substeps); the MuJoCo
        timestep is dt / substeps.
      control: "torque" (gear 1, ctrl [N m], unlimited: the plant contract) or
        "current" (gear K_tau, ctrl [A], ctrlrange +-current_limit).
    Returns:
      the MJCF document as a string.
    """
    dt, substeps = _timestep(p, dt, substeps)
    lc = float(p.com_distance)
    ic = _link_inertia(p)
    if control == "torque":
        act = 'gear="1" ctrllimited="false"'
    elif control == "current":
        act = (f'gear="{_f(p.torque_constant)}" ctrllimited="true" '
               f'ctrlrange="{_f(-p.current_limit)} {_f(p.current_limit)}"')
    else:
        raise ValueError(f"control: got {control!r}; expected 'torque' or 'current'")
    rod = max(2.0 * lc, 0.05)
    return f"""<mujoco model="jaxmpc_pendulum">
  <!-- Generated by jaxmpc.plants.mjx.pendulum_mjcf. SI units. q = 0 hangs down;
       a positive torque increases q. ctrl: {control}. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(dt / substeps)}" integrator="RK4" gravity="0 0 {_f(-p.gravity)}"/>
  <default>
    <geom contype="0" conaffinity="0" group="1"/>
  </default>
  <worldbody>
    <light pos="0 -1 1" dir="0 1 -1"/>
    <body name="link" pos="0 0 0">
      <joint name="hinge" type="hinge" axis="0 1 0" armature="{_f(p.rotor_inertia)}"
             damping="{_f(p.viscous_friction)}" frictionloss="{_f(p.coulomb_friction)}"/>
      <inertial pos="0 0 {_f(-lc)}" mass="{_f(p.mass)}" diaginertia="{_vec([ic, ic, ic])}"/>
      <geom type="capsule" fromto="0 0 0 0 0 {_f(-rod)}" size="0.005"/>
      <geom type="sphere" pos="0 0 {_f(-lc)}" size="0.015" rgba="0.8 0.3 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="motor" joint="hinge" {act}/>
  </actuator>
</mujoco>
"""


def cable_robot_mjcf(
    p: CableRobotParams,
    dt: float | None = None,
    substeps: int | None = None,
    control: Control = "torque",
    position=(0.0, 0.0, 0.4),
    keyframe_ctrl=None,
) -> str:
    """MJCF text of the cable robot (see the module docstring for the model).

    Args:
      p: concrete robot parameters (actuator fields scalar or (6,)).
      dt: control period [s] (default 1 / servo_rate_hz).
      substeps: RK4 steps per control period (default p.substeps).
      control: "torque" (gear 1/r, ctrl = motor torque [N m], unlimited: the
        plant contract) or "current" (gear K_m/r, ctrl [A], ctrlrange
        +-current_limit), the issue's actuator.
      position: (3,) initial CoM position [m] (identity orientation); also the
        "hold" keyframe's pose.
      keyframe_ctrl: optional (6,) ctrl (in `control` units) stored with the
        pose as keyframe "hold".
    Returns:
      the MJCF document as a string.
    """
    dt, substeps = _timestep(p, dt, substeps)
    r = _per_axis(p.pulley_radius)
    arm = _per_axis(p.pulley_inertia) / r**2
    damp = _per_axis(p.viscous_friction) / r**2
    if control == "torque":
        gears = 1.0 / r
        lim = ['ctrllimited="false"'] * N_CABLES
    elif control == "current":
        gears = _per_axis(p.torque_constant) / r
        ilim = _per_axis(p.current_limit)
        lim = [f'ctrllimited="true" ctrlrange="{_f(-i)} {_f(i)}"' for i in ilim]
    else:
        raise ValueError(f"control: got {control!r}; expected 'torque' or 'current'")
    b = np.asarray(p.b, np.float64)
    a = np.asarray(p.a_local, np.float64)
    frame_sites = "\n".join(
        f'    <site name="b{i}" pos="{_vec(b[i])}" size="0.02" rgba="0.2 0.2 0.8 1"/>'
        for i in range(N_CABLES))
    ee_sites = "\n".join(
        f'      <site name="a{i}" pos="{_vec(a[i])}" size="0.01" rgba="0.8 0.2 0.2 1"/>'
        for i in range(N_CABLES))
    tendons = "\n".join(
        f'    <spatial name="cable{i}" armature="{_f(arm[i])}" damping="{_f(damp[i])}" '
        f'width="0.002">\n'
        f'      <site site="b{i}"/>\n      <site site="a{i}"/>\n    </spatial>'
        for i in range(N_CABLES))
    motors = "\n".join(
        f'    <motor name="motor{i}" tendon="cable{i}" gear="{_f(gears[i])}" {lim[i]}/>'
        for i in range(N_CABLES))
    radius = float(np.max(np.linalg.norm(a, axis=1))) or 0.05
    key = ""
    if keyframe_ctrl is not None:
        key = (f'  <keyframe>\n    <key name="hold" qpos="{_vec(position)} 1 0 0 0" '
               f'ctrl="{_vec(keyframe_ctrl)}"/>\n  </keyframe>\n')
    return f"""<mujoco model="jaxmpc_cable_robot">
  <!-- Generated by jaxmpc.plants.mjx.cable_robot_mjcf. SI units, z up, gravity -z.
       Cable i is the spatial tendon b_i -> a_i; its length rho = r theta grows as cable pays out.
       Tendon armature = I_p / r^2, damping = K_nu / r^2 (pulley inertia and friction in cable
       coordinates). ctrl: {control}; a positive ctrl pays out, holding the load needs negative
       (winding) ctrl. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(dt / substeps)}" integrator="RK4" gravity="0 0 {_f(-p.gravity)}"/>
  <default>
    <geom contype="0" conaffinity="0" group="1"/>
  </default>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1"/>
{frame_sites}
    <body name="end_effector" pos="{_vec(position)}">
      <freejoint name="pose"/>
      <inertial pos="0 0 0" mass="{_f(p.mass)}" diaginertia="{_vec(p.inertia_diag)}"/>
      <geom type="cylinder" size="{_f(radius)} 0.005" rgba="0.7 0.7 0.7 1"/>
{ee_sites}
    </body>
  </worldbody>
  <tendon>
{tendons}
  </tendon>
  <actuator>
{motors}
  </actuator>
{key}</mujoco>
"""


# ------------------------------------------------------------ compiled models


def pendulum_model(
    p: PendulumParams,
    dt: float | None = None,
    substeps: int | None = None,
    friction_row: bool = True,
) -> tuple[mujoco.MjModel, mjx.Model]:
    """Compiles the torque-driven pendulum for MuJoCo C and MJX.

    Args:
      friction_row: keep the joint's frictionloss constraint row in the MJX
        model even when p.coulomb_friction == 0 (its bound is then
        MIN_FRICTIONLOSS = 1e-12 N m: a zero bound would lock the joint).
        MJX decides at `put_model` time which rows exist, so without the row
        a batch could not vary the Coulomb friction.
    Returns:
      (mujoco.MjModel from `pendulum_mjcf(p, dt, substeps)`, mjx.Model).
    """
    mjm = mujoco.MjModel.from_xml_string(pendulum_mjcf(p, dt, substeps))
    assert mjm.nbody == 2 and mjm.nq == 1 and mjm.nu == 1
    if not (friction_row and mjm.dof_frictionloss[0] == 0):
        return mjm, mjx.put_model(mjm)
    with_row = copy.copy(mjm)  # a deep copy
    with_row.dof_frictionloss[:] = 1.0
    m = mjx.put_model(with_row)
    floss = np.full_like(mjm.dof_frictionloss, MIN_FRICTIONLOSS)
    return mjm, m.replace(dof_frictionloss=jnp.asarray(floss, m.dof_damping.dtype))


def cable_robot_model(
    p: CableRobotParams,
    dt: float | None = None,
    substeps: int | None = None,
    position=(0.0, 0.0, 0.4),
) -> tuple[mujoco.MjModel, mjx.Model]:
    """Compiles the torque-driven cable robot for MuJoCo C and MJX.

    Returns:
      (mujoco.MjModel from `cable_robot_mjcf(p, dt, substeps)`, mjx.Model).
    """
    mjm = mujoco.MjModel.from_xml_string(
        cable_robot_mjcf(p, dt, substeps, position=position))
    assert mjm.nbody == 2 and mjm.nq == 7 and mjm.nv == 6 and mjm.ntendon == N_CABLES
    names = [mjm.site(i).name for i in range(mjm.nsite)]
    assert names == [f"b{i}" for i in range(N_CABLES)] + [f"a{i}" for i in range(N_CABLES)]
    return mjm, mjx.put_model(mjm)


# ---------------------------------------------------- params -> model fields


def _like(x, ref: jax.Array) -> jax.Array:
    return jnp.asarray(x, dtype=ref.dtype)


def pendulum_with_params(model: mjx.Model, p: PendulumParams) -> mjx.Model:
    """The pendulum model with every physical field taken from `p`.

    `p` may be traced (vmapped, differentiated). Fields written: body_mass,
    body_subtreemass, body_ipos (l_c), body_inertia (I_pivot - m l_c^2),
    dof_armature (rotor inertia), dof_damping (V), dof_frictionloss (F_c,
    at least MIN_FRICTIONLOSS), dof_invweight0 (1 / total inertia, which
    scales the friction row's softness as MuJoCo's mj_setConst would) and
    opt.gravity. Not model fields: substeps (static; it picks the timestep in
    `pendulum_step`); unused: torque_constant, current_limit, encoder,
    coulomb_velocity_scale (MuJoCo's friction is not smoothed).
    The friction row must exist in `model` (see `pendulum_model`), or the
    Coulomb friction is silently ignored.
    """
    ref = model.body_mass
    m = _like(p.mass, ref)
    lc = _like(p.com_distance, ref)
    ic = _like(p.inertia_pivot, ref) - m * lc**2
    zero = jnp.zeros((), ref.dtype)
    total = _like(p.inertia_pivot, ref) + _like(p.rotor_inertia, ref)
    return model.replace(
        body_mass=model.body_mass.at[_LINK].set(m),
        body_subtreemass=jnp.stack([m, m]),
        body_ipos=model.body_ipos.at[_LINK].set(jnp.stack([zero, zero, -lc])),
        body_inertia=model.body_inertia.at[_LINK].set(jnp.stack([ic, ic, ic])),
        dof_armature=jnp.reshape(_like(p.rotor_inertia, ref), (1,)),
        dof_damping=jnp.reshape(_like(p.viscous_friction, ref), (1,)),
        dof_frictionloss=jnp.reshape(
            jnp.maximum(_like(p.coulomb_friction, ref), MIN_FRICTIONLOSS), (1,)),
        dof_invweight0=jnp.reshape(1.0 / total, (1,)),
        opt=model.opt.replace(gravity=jnp.stack([zero, zero, -_like(p.gravity, ref)])),
    )


def cable_robot_with_params(model: mjx.Model, p: CableRobotParams) -> mjx.Model:
    """The robot model with every physical field taken from `p`.

    `p` may be traced. Fields written: body_mass, body_subtreemass,
    body_inertia (payload), site_pos (b, a_local), tendon_armature
    (I_p / r^2), tendon_damping (K_nu / r^2), actuator_gear (1 / r: ctrl is
    torque) and opt.gravity. Not model fields: substeps (static; it picks the
    timestep in `cable_robot_step`); unused: torque_constant, current_limit,
    encoder, gyroscopic (MuJoCo always has the gyroscopic term).
    """
    ref = model.body_mass
    r = jnp.broadcast_to(_like(p.pulley_radius, ref), (N_CABLES,))
    ip = jnp.broadcast_to(_like(p.pulley_inertia, ref), (N_CABLES,))
    kv = jnp.broadcast_to(_like(p.viscous_friction, ref), (N_CABLES,))
    m = _like(p.mass, ref)
    zero = jnp.zeros((), ref.dtype)
    site_pos = model.site_pos.at[_B_SITES].set(_like(p.b, ref)).at[_A_SITES].set(
        _like(p.a_local, ref))
    return model.replace(
        body_mass=model.body_mass.at[_EE].set(m),
        body_subtreemass=jnp.stack([m, m]),
        body_inertia=model.body_inertia.at[_EE].set(_like(p.inertia_diag, ref)),
        site_pos=site_pos,
        tendon_armature=ip / r**2,
        tendon_damping=kv / r**2,
        actuator_gear=model.actuator_gear.at[:, 0].set(1.0 / r),
        opt=model.opt.replace(gravity=jnp.stack([zero, zero, -_like(p.gravity, ref)])),
    )


# ----------------------------------------------------------------- stepping


def substep_count(dt: float, timestep: float) -> int:
    """round(dt / timestep), checked: dt must be a whole number of MuJoCo steps."""
    n = int(round(float(dt) / timestep))
    if n < 1 or abs(n * timestep - float(dt)) > 1e-9 * float(dt):
        raise ValueError(
            f"dt: got {dt!r}; expected a positive multiple of the model timestep {timestep!r}")
    return n


_RK4_A = (0.0, 0.5, 0.5, 1.0)  # stage i is evaluated at y0 + A[i] h k_{i-1}
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def _integrate_pos(model: mjx.Model, qpos: jax.Array, qvel: jax.Array, h) -> jax.Array:
    """MuJoCo's mj_integratePos: qpos (+) h qvel, quaternions right-multiplied
    by exp(h omega_body) and renormalised (mju_quatIntegrate)."""
    out, qi, vi = [], 0, 0

    def quat(q, w):
        q = cable_robot.quat_multiply(q, cable_robot.quat_exp(h * w))
        return cable_robot.quat_normalize(q)

    for jtype in np.asarray(model.jnt_type):
        if jtype == mujoco.mjtJoint.mjJNT_FREE:
            out += [qpos[qi:qi + 3] + h * qvel[vi:vi + 3],
                    quat(qpos[qi + 3:qi + 7], qvel[vi + 3:vi + 6])]
            qi, vi = qi + 7, vi + 6
        elif jtype == mujoco.mjtJoint.mjJNT_BALL:
            out.append(quat(qpos[qi:qi + 4], qvel[vi:vi + 3]))
            qi, vi = qi + 4, vi + 3
        else:  # hinge, slide
            out.append(qpos[qi:qi + 1] + h * qvel[vi:vi + 1])
            qi, vi = qi + 1, vi + 1
    return jnp.concatenate(out)


def _same_types(new, old):
    """Casts `new` to the dtypes of `old`: mjx.forward returns a few integer
    bookkeeping fields (tendon wrap addresses) as int64 where make_data made
    int32, which a loop carry cannot take."""
    return jax.tree_util.tree_map(lambda y, y0: y.astype(y0.dtype), new, old)


def _rotational_dofs(model: mjx.Model) -> list[int]:
    """First dof of each ball joint and of each free joint's rotation (static)."""
    out = []
    for jtype, adr in zip(np.asarray(model.jnt_type), np.asarray(model.jnt_dofadr)):
        if jtype == mujoco.mjtJoint.mjJNT_FREE:
            out.append(int(adr) + 3)
        elif jtype == mujoco.mjtJoint.mjJNT_BALL:
            out.append(int(adr))
    return out


def _dexp_inv(model: mjx.Model, phi: jax.Array, qvel: jax.Array) -> jax.Array:
    """qvel with each rotational block w replaced by the Lie-algebra rate
    w + phi x w / 2 + phi x (phi x w) / 12 of q = q0 exp(phi) (third order)."""
    for i in _rotational_dofs(model):
        p, w = phi[i:i + 3], qvel[i:i + 3]
        c = jnp.cross(p, w)
        qvel = qvel.at[i:i + 3].set(w + 0.5 * c + jnp.cross(p, c) / 12.0)
    return qvel


def rk4_step(model: mjx.Model, d: mjx.Data) -> mjx.Data:
    """One RK4 step of MuJoCo C 4.0.1 (`mj_RungeKutta`), on `mjx.forward`.

    Four `mjx.forward` stages; stage i sits at qpos0 (+) A[i] h k_{i-1},
    qvel0 + A[i] h qacc_{i-1}; then qvel += h sum_i B[i] qacc_i and
    qpos (+)= h sum_i B[i] k_i. For hinge and slide joints k_i is the stage
    velocity. For free and ball joints the orientation is q0 exp(phi) and k_i
    is the Lie-algebra rate dexp^-1_phi(omega_i) (Runge-Kutta-Munthe-Kaas),
    which keeps the orientation 4th order. This is what MuJoCo C 4.0.1 does:
    the same stages evaluated with C's mj_forward reproduce `mujoco.mj_step`
    bit for bit, and on mjx.forward they agree with it to ~1e-16 per step
    (tests/test_mjx.py checks 1 s trajectories to 4.4e-15 in qpos: close, not
    bit for bit). MJX 3.17's own
    `mjx.step` skips the dexp^-1 term, which makes its orientation only 2nd
    order (its one-step error drops 4x, not 16x, when h halves), so it
    drifts from MuJoCo C by ~1e-8 over a second of the robot's motion at
    h = 0.5 ms.

    The stages run in a rolled `lax.scan`, so the compiled program holds one
    copy of `mjx.forward` (mjx.step holds four): about 2x faster to compile
    on the CPU. Models with activation states (na > 0) are not supported.
    """
    if model.na:
        raise NotImplementedError("rk4_step: activation states (na > 0); use mjx.step")
    h = model.opt.timestep
    zeros = jnp.zeros_like(d.qvel)

    def stage(carry, ab):
        k, kqacc, sum_k, sum_qacc, x = carry
        a, b = ab
        phi = (a * h) * k
        qpos = jnp.where(a == 0, d.qpos, _integrate_pos(model, d.qpos, a * k, h))
        qvel = d.qvel + (a * h) * kqacc
        x = _same_types(mjx.forward(model, x.replace(qpos=qpos, qvel=qvel)), x)
        k = _dexp_inv(model, phi, qvel)
        return (k, x.qacc, sum_k + b * k, sum_qacc + b * x.qacc, x), None

    ab = (jnp.asarray(_RK4_A, d.qvel.dtype), jnp.asarray(_RK4_B, d.qvel.dtype))
    (_, _, sum_k, sum_qacc, x), _ = jax.lax.scan(stage, (zeros, zeros, zeros, zeros, d), ab)
    return x.replace(
        qpos=_integrate_pos(model, d.qpos, sum_k, h),
        qvel=d.qvel + sum_qacc * h,
        qacc_warmstart=x.qacc,
        time=d.time + h,
    )


def mjx_step(model: mjx.Model, data: mjx.Data, state: MjxState, ctrl: jax.Array,
             n: int, use_mjx_step: bool = False) -> MjxState:
    """n MuJoCo RK4 steps of `model` from `state` under constant ctrl.

    Args:
      model: an RK4 mjx.Model (possibly from `*_with_params`, possibly batched).
      data: any mjx.Data of the model, used as a template: only qpos, qvel,
        qacc_warmstart and ctrl come from the arguments, everything else is
        recomputed by `mjx.forward`.
      state: the state to advance; ctrl: (nu,) actuator controls.
      n: number of MuJoCo steps (static).
      use_mjx_step: step with MJX's own `mjx.step` instead of `rk4_step`
        (same for hinge joints; 2nd-order orientation for free joints, see
        `rk4_step`; about 2x slower to compile on the CPU).
    Use this directly to batch over mjx.Models with explicit `in_axes`.
    """
    d = data.replace(
        qpos=state.qpos, qvel=state.qvel, qacc_warmstart=state.qacc_warmstart,
        ctrl=jnp.reshape(ctrl, data.ctrl.shape).astype(data.ctrl.dtype),
    )
    one = mjx.step if use_mjx_step else rk4_step

    def body(_, x):
        return _same_types(one(model, x), x)

    d = body(0, d) if n == 1 else jax.lax.fori_loop(0, n, body, d)
    return MjxState(d.qpos, d.qvel, d.qacc_warmstart)


def _make_step(model: mjx.Model, with_params: Callable, use_mjx_step: bool) -> Callable:
    """step(p, state, torque, dt) on an explicitly given model."""
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
        raise ValueError("the MJX plants need an RK4 model (integrator=\"RK4\")")
    data = mjx.make_data(model)
    timestep = float(np.asarray(model.opt.timestep))

    def step(p, state: MjxState, torque: jax.Array, dt) -> MjxState:
        """Advances the plant by dt [s] (a Python float) under constant torque [N m]."""
        n = substep_count(dt, timestep)
        return mjx_step(with_params(model, p), data, state, torque, n, use_mjx_step)

    return step


@functools.lru_cache(maxsize=None)
def _default_model(kind: str, timestep: float, x64: bool) -> tuple[mjx.Model, mjx.Data]:
    """The default-parameter model of `kind` with MuJoCo timestep `timestep`
    and a template Data (cached per timestep and float width). Built eagerly
    even when first asked for inside a jit trace."""
    del x64  # part of the cache key: put_model makes float32 or float64 arrays
    with jax.ensure_compile_time_eval():
        if kind == "pendulum":
            _, model = pendulum_model(pendulum.default_params(), dt=timestep, substeps=1)
        else:
            _, model = cable_robot_model(cable_robot.default_params(), dt=timestep, substeps=1)
        return model, mjx.make_data(model)


def _contract_step(kind: str, with_params: Callable, p, state: MjxState, torque, dt) -> MjxState:
    timestep = float(dt) / p.substeps
    model, data = _default_model(kind, timestep, bool(jax.config.jax_enable_x64))
    return mjx_step(with_params(model, p), data, state, torque, p.substeps)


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
    return _contract_step("pendulum", pendulum_with_params, p, state, torque, dt)


def pendulum_plant(
    p: PendulumParams,
    model: mjx.Model | None = None,
    use_mjx_step: bool = False,
) -> Plant:
    """The MJX pendulum behind the plant contract.

    Args:
      p: the parameters (`Plant.params`); p.substeps MuJoCo steps per `step`,
        as in the hand-written plant.
      model: step this compiled mjx.Model instead (from `pendulum_model`;
        `step`'s dt must then be a whole multiple of its timestep).
      use_mjx_step: with `model`, integrate with MJX's own `mjx.step`
        instead of `rk4_step` (identical for a hinge).
    """
    if model is None:
        return Plant(p, pendulum_initial_state, pendulum_step, pendulum_joints)
    step = _make_step(model, pendulum_with_params, use_mjx_step)
    return Plant(p, pendulum_initial_state, step, pendulum_joints)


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
    q = cable_robot.quat_normalize(jnp.asarray(quat, dtype))
    omega_body = cable_robot.quat_to_rotation(q).T @ as3(angular_velocity)
    return MjxState(
        jnp.concatenate([as3(position), q]),
        jnp.concatenate([as3(velocity), omega_body]),
        jnp.zeros(6, dtype),
    )


def cable_robot_pose(state: MjxState) -> cable_robot.CableRobotState:
    """The MJX state as a hand-written `CableRobotState` (world-axes twist)."""
    quat = state.qpos[3:7]
    omega = cable_robot.quat_to_rotation(quat) @ state.qvel[3:6]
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
    return _contract_step("cable_robot", cable_robot_with_params, p, state, torque, dt)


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


def cable_robot_plant(
    p: CableRobotParams,
    model: mjx.Model | None = None,
    use_mjx_step: bool = False,
) -> Plant:
    """The MJX cable robot behind the plant contract (arguments as `pendulum_plant`;
    `use_mjx_step` makes the orientation 2nd order, see `rk4_step`)."""
    if model is None:
        return Plant(p, cable_robot_initial_state, cable_robot_step, cable_robot_joints)
    step = _make_step(model, cable_robot_with_params, use_mjx_step)
    return Plant(p, cable_robot_initial_state, step, cable_robot_joints)


# ------------------------------------------------------------ jaxmpc.rollout


class RolloutPlant(NamedTuple):
    """The plant functions `jaxmpc.rollout.rollout` calls (its `_Plant`)."""

    initial_state: Callable
    step: Callable
    joints: Callable
    tensions: Callable


def rollout_plant(cfg: Any) -> RolloutPlant:
    """The MJX plant for a `jaxmpc.rollout.LoopConfig` (cfg.plant).

    initial_state(p) for the pendulum (hanging still); initial_state(p, traj)
    for the robot (at traj.start, identity orientation, at rest).
    """
    if cfg.plant == "pendulum":
        def no_tension(p, state, torque):
            return jnp.full((N_CABLES,), jnp.inf, state.qpos.dtype)

        return RolloutPlant(lambda p: pendulum_initial_state(p), pendulum_step, pendulum_joints,
                            no_tension)

    def init(p, traj):
        ident = jnp.asarray([1.0, 0.0, 0.0, 0.0], jnp.result_type(p.mass))
        return cable_robot_initial_state(p, traj.start, ident)

    return RolloutPlant(init, cable_robot_step, cable_robot_joints, cable_robot_tensions)


# ------------------------------------------------------------------- export


def export_mjcf(out_dir: str | Path, control: Control = "current") -> list[Path]:
    """Writes pendulum.xml and cable_robot.xml from the default parameters.

    Args:
      out_dir: directory (created if missing).
      control: "current" (default: the issue's actuators, gear K_m/r with
        ctrl = motor current [A] and ctrlrange = +-current_limit) or "torque"
        (the plant contract's input, gear 1/r and ctrl [N m]).
    Returns:
      the written paths. The robot file has a keyframe "hold": the trajectory's
      start pose and the model's static holding input there.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with jax.enable_x64(True):  # the file's numbers are the TOML's, not float32-rounded
        pp = pendulum.default_params()
        rp = cable_robot.default_params()
        start = np.asarray(cable_robot.default_trajectory().start, np.float64)
        hold = np.asarray(cable_robot.bias(
            rp, jnp.asarray(start), jnp.asarray([1.0, 0.0, 0.0, 0.0]), jnp.zeros(N_CABLES)))
    if control == "current":
        hold = hold / _per_axis(rp.torque_constant)
    paths = [out / "pendulum.xml", out / "cable_robot.xml"]
    paths[0].write_text(pendulum_mjcf(pp, control=control))
    paths[1].write_text(cable_robot_mjcf(rp, control=control, position=start, keyframe_ctrl=hold))
    return paths


__all__ = [
    "MjxState",
    "Plant",
    "cable_robot_initial_state",
    "cable_robot_joints",
    "cable_robot_mjcf",
    "cable_robot_model",
    "cable_robot_plant",
    "cable_robot_pose",
    "cable_robot_step",
    "cable_robot_tensions",
    "cable_robot_with_params",
    "export_mjcf",
    "mjx_step",
    "pendulum_initial_state",
    "pendulum_joints",
    "pendulum_mjcf",
    "pendulum_model",
    "pendulum_plant",
    "pendulum_step",
    "pendulum_with_params",
    "rk4_step",
    "rollout_plant",
    "RolloutPlant",
    "substep_count",
]
