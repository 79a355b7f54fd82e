"""Parameters -> the MJX model fields that depend on them (traceable, vmappable)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from jaxmpc.plants.cable_robot import N_CABLES, CableRobotParams
from jaxmpc.plants.mjx.mjcf import A_SITES, B_SITES, EE_BODY, LINK_BODY, MIN_FRICTIONLOSS
from jaxmpc.plants.pendulum import PendulumParams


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
        body_mass=model.body_mass.at[LINK_BODY].set(m),
        body_subtreemass=jnp.stack([m, m]),
        body_ipos=model.body_ipos.at[LINK_BODY].set(jnp.stack([zero, zero, -lc])),
        body_inertia=model.body_inertia.at[LINK_BODY].set(jnp.stack([ic, ic, ic])),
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
    site_pos = model.site_pos.at[B_SITES].set(_like(p.b, ref)).at[A_SITES].set(
        _like(p.a_local, ref))
    return model.replace(
        body_mass=model.body_mass.at[EE_BODY].set(m),
        body_subtreemass=jnp.stack([m, m]),
        body_inertia=model.body_inertia.at[EE_BODY].set(_like(p.inertia_diag, ref)),
        site_pos=site_pos,
        tendon_armature=ip / r**2,
        tendon_damping=kv / r**2,
        actuator_gear=model.actuator_gear.at[:, 0].set(1.0 / r),
        opt=model.opt.replace(gravity=jnp.stack([zero, zero, -_like(p.gravity, ref)])),
    )
