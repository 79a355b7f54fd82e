"""Direct-drive pendulum: parameters, joint-space model and simulated plant.

Conventions: one joint, q = 0 hangs straight down, q grows counter-clockwise;
a positive motor torque accelerates q positively. Joint vectors have shape
(1,) so that the controllers treat the pendulum and the robot alike.

Model (what the controller believes, paper eq. (5) with h = 0):
    M = I_pivot + I_rotor                        (1, 1)  [kg m^2]
    h_N = V qd + m g l_c sin(q)                  (1,)    [N m]

Plant (the truth) adds the Coulomb friction the model leaves out,
smoothed so that gradients exist:
    M qdd = tau - V qd - m g l_c sin(q) - F_c tanh(qd / v_c)
with v_c = `coulomb_velocity_scale` (default 1e-2 rad/s: below 1 % of the
smallest reference speed, so the friction is within 1 % of its full value
above 0.03 rad/s).
It is integrated with classical RK4 over `substeps` equal substeps of dt.

Example:
    >>> from jaxmpc import pendulum
    >>> p = pendulum.default_params()
    >>> s = pendulum.initial_state(p, q=0.1)
    >>> s = pendulum.step(p, s, jnp.zeros(1), 2e-3)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxmpc.core import fastmath, integrators
from jaxmpc.core.pytree import pytree_dataclass

_STATIC = ("substeps", "integrator")
RK4, SEMI_IMPLICIT_EULER = 0, 1


@pytree_dataclass(static=_STATIC)
class PendulumParams:
    """Pendulum parameters (SI units); float fields are pytree leaves.

    Attributes:
      gravity: [m/s^2].
      mass: link mass m [kg].
      com_distance: pivot to centre of mass l_c [m].
      inertia_pivot: link inertia about the pivot [kg m^2].
      tip_distance: pivot to the link's tip, where a payload attaches [m].
      rotor_inertia: motor rotor inertia [kg m^2].
      torque_constant: K_tau [N m / A].
      current_limit: |u| bound [A].
      viscous_friction: V [N m s / rad].
      coulomb_friction: F_c [N m], plant only.
      coulomb_velocity_scale: v_c of the tanh smoothing [rad/s], plant only.
      encoder_counts_per_rev: encoder resolution [counts/rev].
      servo_rate_hz: control rate [Hz].
      substeps: integrator substeps per plant step (static).
      integrator: RK4 (0, default) or SEMI_IMPLICIT_EULER (1: symplectic Euler,
        velocity first, 1st order, one evaluation per substep) (static).
    """

    gravity: jax.Array
    mass: jax.Array
    com_distance: jax.Array
    inertia_pivot: jax.Array
    tip_distance: jax.Array
    rotor_inertia: jax.Array
    torque_constant: jax.Array
    current_limit: jax.Array
    viscous_friction: jax.Array
    coulomb_friction: jax.Array
    coulomb_velocity_scale: jax.Array
    encoder_counts_per_rev: jax.Array
    servo_rate_hz: jax.Array
    substeps: int = 2
    integrator: int = 0


@pytree_dataclass()
class PendulumExperiment:
    """The paper's Fig. 2 experiment: piecewise-constant velocity steps.

    Attributes:
      horizon_velocity: H_p for velocity MPC.
      velocity_steps: (k,) reference speeds [rad/s].
      step_duration: seconds per step [s].
    """

    horizon_velocity: jax.Array
    velocity_steps: jax.Array
    step_duration: jax.Array


class PendulumState(NamedTuple):
    """Plant state.

    Attributes:
      q: (1,) joint angle [rad], 0 hanging down.
      qd: (1,) joint velocity [rad/s].
    """

    q: jax.Array
    qd: jax.Array


def total_inertia(p: PendulumParams) -> jax.Array:
    """Link plus rotor inertia about the joint axis [kg m^2] (scalar)."""
    return p.inertia_pivot + p.rotor_inertia


def gravity_torque(p: PendulumParams, q: jax.Array) -> jax.Array:
    """g(q) = m g l_c sin(q) [N m], same shape as q."""
    return p.mass * p.gravity * p.com_distance * fastmath.sin(q)


def mass_matrix(p: PendulumParams, q: jax.Array) -> jax.Array:
    """Model inertia M(q): (1, 1) [kg m^2] (constant for the pendulum)."""
    del q
    return jnp.reshape(total_inertia(p), (1, 1))


def bias(p: PendulumParams, q: jax.Array, qd: jax.Array) -> jax.Array:
    """Model bias h_N = h + V qd + g(q): (1,) [N m] (h = 0 for one joint)."""
    return p.viscous_friction * qd + gravity_torque(p, q)


def terms(p: PendulumParams, q: jax.Array, qd: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The model contract: (M (1, 1) [kg m^2], h_N (1,) [N m])."""
    return mass_matrix(p, q), bias(p, q, qd)


def initial_state(p: PendulumParams, q=0.0, qd=0.0) -> PendulumState:
    """A state with angle q [rad] and velocity qd [rad/s] (scalars or (1,))."""
    dtype = jnp.result_type(p.mass)
    return PendulumState(
        jnp.reshape(jnp.asarray(q, dtype), (1,)), jnp.reshape(jnp.asarray(qd, dtype), (1,))
    )


def acceleration(p: PendulumParams, q, qd, torque) -> jax.Array:
    """Plant joint acceleration [rad/s^2], including smoothed Coulomb friction."""
    friction = p.coulomb_friction * jnp.tanh(qd / p.coulomb_velocity_scale)
    return (torque - bias(p, q, qd) - friction) / total_inertia(p)


def step(p: PendulumParams, state: PendulumState, torque: jax.Array, dt) -> PendulumState:
    """Advances the plant by dt [s] under a constant motor torque (1,) [N m]."""
    torque = jnp.reshape(torque, (1,))
    h = dt / p.substeps

    def f(s: PendulumState) -> PendulumState:
        return PendulumState(s.qd, acceleration(p, s.q, s.qd, torque))

    if p.integrator == SEMI_IMPLICIT_EULER:
        for _ in range(p.substeps):
            qd = state.qd + h * acceleration(p, state.q, state.qd, torque)
            state = PendulumState(state.q + h * qd, qd)
        return state
    for _ in range(p.substeps):
        state = integrators.rk4(f, state, h, stages="unrolled")
    return state


def joints(p: PendulumParams, state: PendulumState) -> tuple[jax.Array, jax.Array]:
    """(q (1,) [rad], qd (1,) [rad/s]): what the encoder measures, before quantisation."""
    del p
    return state.q, state.qd


def energy(p: PendulumParams, state: PendulumState) -> jax.Array:
    """Kinetic plus potential energy [J] (zero potential at the pivot height)."""
    kinetic = 0.5 * total_inertia(p) * state.qd[0] ** 2
    potential = -p.mass * p.gravity * p.com_distance * jnp.cos(state.q[0])
    return kinetic + potential


__all__ = [
    "PendulumExperiment",
    "PendulumParams",
    "PendulumState",
    "RK4",
    "SEMI_IMPLICIT_EULER",
    "acceleration",
    "bias",
    "energy",
    "gravity_torque",
    "initial_state",
    "joints",
    "mass_matrix",
    "step",
    "terms",
    "total_inertia",
]
