"""Stepping MJX models: MuJoCo C's RK4 written on `mjx.forward`, and the cached
default models the contract plants step."""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxmpc.core.quaternions import quat_exp, quat_multiply, quat_normalize
from jaxmpc.plants.registry import get as plant_kind
from jaxmpc.plants.mjx.mjcf import cable_robot_model, pendulum_model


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
        q = quat_multiply(q, quat_exp(h * w))
        return quat_normalize(q)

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
    (tests/test_mjx.py checks 1 s trajectories to 1e-11). MJX 3.17's own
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


def make_step(model: mjx.Model, with_params: Callable, use_mjx_step: bool) -> Callable:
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
def default_model(kind: str, timestep: float, x64: bool) -> tuple[mjx.Model, mjx.Data]:
    """The default-parameter model of `kind` with MuJoCo timestep `timestep`
    and a template Data (cached per timestep and float width). Built eagerly
    even when first asked for inside a jit trace."""
    del x64  # part of the cache key: put_model makes float32 or float64 arrays
    with jax.ensure_compile_time_eval():
        build = pendulum_model if kind == "pendulum" else cable_robot_model
        _, model = build(plant_kind(kind).defaults()[0], dt=timestep, substeps=1)
        return model, mjx.make_data(model)


def contract_step(kind: str, with_params: Callable, p, state: MjxState, torque, dt) -> MjxState:
    timestep = float(dt) / p.substeps
    model, data = default_model(kind, timestep, bool(jax.config.jax_enable_x64))
    return mjx_step(with_params(model, p), data, state, torque, p.substeps)
