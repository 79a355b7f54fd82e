"""Encoders: quantised angles, backward-difference velocity, optional noise.

The paper blames the PID's noisy velocity control on differentiating the
encoder twice; modelling the encoder as quantised counts makes that effect
appear in simulation (paper-notes, "Things the paper leaves open").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class EncoderState(NamedTuple):
    """Attributes: last_angle (n,): the previous quantised reading [rad]."""

    last_angle: jax.Array


def quantize(angle: jax.Array, counts_per_rev) -> jax.Array:
    """Rounds an angle [rad] to the encoder's grid 2 pi / counts.

    The forward value is quantised; the gradient is the identity
    (straight-through), so tuning through a quantised loop still gets gradients.
    """
    quantum = 2 * jnp.pi / counts_per_rev
    return angle + jax.lax.stop_gradient(jnp.round(angle / quantum) * quantum - angle)


def read(angle, counts_per_rev, noise_std=0.0, key=None, quantized: bool = True) -> jax.Array:
    """One encoder reading (n,) [rad]: Gaussian noise (std [rad], drawn from
    `key`) is added to the true angle, then the sum is quantised."""
    if key is not None:
        angle = angle + noise_std * jax.random.normal(key, jnp.shape(angle), jnp.result_type(angle))
    return quantize(angle, counts_per_rev) if quantized else angle


def init(angle: jax.Array) -> EncoderState:
    """Encoder state at rest: the first velocity estimate is zero."""
    return EncoderState(angle)


def measure(state: EncoderState, reading: jax.Array, Ts) -> tuple[jax.Array, jax.Array, EncoderState]:
    """(angle (n,) [rad], backward-difference velocity (n,) [rad/s], new state)."""
    return reading, (reading - state.last_angle) / Ts, EncoderState(reading)
