"""Operating points of the closed loop, one entry per plant.

  * Robot: held still at the trajectory's start pose. The reference is that
    pose's joint angles (through the model's geometry, as in the rollout) and
    zero velocity, the plant is at rest, and the controller is in its holding
    state (`rollout.initial_loop_state`: PID integrator preloaded, MPC d = 0).
  * Pendulum: turning at a constant speed (default 4 rad/s) through a given
    angle, with the reference moving with it. Every angle-like state at t_{k+1}
    is measured from the nominal state advanced by speed * T_s (a frozen-phase
    linearisation: see the package docstring).

The per-plant pieces (`POINTS`, keyed by the registry's plant names) live here
only; the rest of `jaxmpc.stability` asks `get(cfg.plant)`. They stay out of
`plants.registry` because they need the loop's state (`rollout`), which imports
the registry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from jaxmpc import control, sensors
from jaxmpc import rollout as ro
from jaxmpc.core.quaternions import identity_quaternion
from jaxmpc.plants import cable_robot, pendulum


class OperatingPoint(NamedTuple):
    """The nominal loop state at step k and k + 1, and the target at step k.

    Attributes:
      state: LoopState at t_k; next_state: the nominal LoopState at t_{k+1}
        (equal to `state` at a hold; angle-like states advanced by
        speed * Ts for the pendulum); target: control.Target at t_k.
    """

    state: ro.LoopState
    next_state: ro.LoopState
    target: control.Target


class PlantPoint(NamedTuple):
    """How one plant is linearised and held.

    Attributes:
      default_speed: the operating speed when none is given [rad/s]; None: the
        plant is only linearised at a held pose (speed 0).
      point: (cfg, sc, controller, speed, phase) -> OperatingPoint.
      hold_reference: (reference, speed, kick) -> the operating point as a
        rollout reference; kick > 0 [m] (robot only) starts the plant that far
        off the held pose, the reference stepping back to it in the first
        period (`ValidationConfig.kick`).
    """

    default_speed: float | None
    point: Callable
    hold_reference: Callable

    @property
    def moves(self) -> bool:
        return self.default_speed is not None


def _pendulum_state(cfg, sc, controller, speed, phase):
    p = sc.plant
    dtype = sc.model.mass.dtype
    q = jnp.full((1,), phase, dtype)
    qd = jnp.full((1,), speed, dtype)
    friction = p.coulomb_friction * jnp.tanh(qd / p.coulomb_velocity_scale)
    u_hold = (pendulum.bias(p, q, qd) + friction) / p.torque_constant
    n = 1
    obs = control.Observation(q, qd, jnp.zeros((n, n), dtype), jnp.zeros(n, dtype))
    state = ro.LoopState(pendulum.PendulumState(q, qd), sensors.EncoderState(q - speed * cfg.Ts),
                         controller.init(obs, u_hold), (), u_hold)
    steps = jnp.arange(1, cfg.hp_max + 1, dtype=dtype)[:, None]
    target = control.Target(q, qd, q + steps * (speed * cfg.Ts),
                            jnp.broadcast_to(qd, (cfg.hp_max, n)))
    return state, target


def _pendulum_point(cfg, sc, controller, speed, phase) -> OperatingPoint:
    state, target = _pendulum_state(cfg, sc, controller, speed, phase)
    nxt, _ = _pendulum_state(cfg, sc, controller, speed, phase + speed * cfg.Ts)
    return OperatingPoint(state, nxt, target)


def _robot_point(cfg, sc, controller, speed, phase) -> OperatingPoint:
    del speed, phase
    dtype = sc.model.mass.dtype
    state = ro.initial_loop_state(cfg, sc, ro.plant_functions(cfg), controller)
    theta = cable_robot.inverse_kinematics(sc.model, sc.reference.start.astype(dtype),
                                           identity_quaternion(dtype))
    n = cfg.n_joints
    target = control.Target(theta, jnp.zeros(n, dtype), jnp.broadcast_to(theta, (cfg.hp_max, n)),
                            jnp.zeros((cfg.hp_max, n), dtype))
    return OperatingPoint(state, state, target)


def _pendulum_hold(reference, speed, kick=0.0):
    if kick:
        raise ValueError("kick: the pendulum's operating point is a constant speed, not a "
                         "held pose; use kick = 0")
    steps = jnp.full((1,), speed, reference.velocity_steps.dtype)
    return dataclasses.replace(reference, velocity_steps=steps)


KICK_DIRECTION = (1.0, 2.0, 3.0)
"""The direction of a robot hold's kick (normalised): oblique, so that it
excites the platform's modes in every axis, the dominant one included."""
KICK_STEP = 1e-6
"""The kicked reference's move time [s]: far below T_s, so that the reference
is start + kick at t_0 and the held pose from t_1 on, with zero velocity."""


def _robot_hold(reference, speed, kick=0.0):
    del speed
    if not kick:
        return dataclasses.replace(reference, end=reference.start)
    dtype = reference.start.dtype
    d = jnp.asarray(KICK_DIRECTION, dtype)
    return dataclasses.replace(reference, start=reference.start + kick * d / jnp.linalg.norm(d),
                               end=reference.start, duration=jnp.asarray(KICK_STEP, dtype))


POINTS = {
    "pendulum": PlantPoint(4.0, _pendulum_point, _pendulum_hold),
    "cable_robot": PlantPoint(None, _robot_point, _robot_hold),
}


def get(plant: str) -> PlantPoint:
    """The operating-point entry of `plant` (a registry name)."""
    if plant not in POINTS:
        raise ValueError(f"plant: got {plant!r}; expected one of {tuple(POINTS)}")
    return POINTS[plant]


__all__ = ["KICK_DIRECTION", "KICK_STEP", "POINTS", "OperatingPoint", "PlantPoint", "get"]
