"""Unit quaternions [w, x, y, z] and small rotation-vector maps (jittable, NaN-free
at zero rotation). Shared by the cable-robot plant, its model and the stability chart."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def quat_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b of (4,) quaternions [w, x, y, z]."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_to_rotation(q: jax.Array) -> jax.Array:
    """(3, 3) rotation matrix of a unit quaternion (4,) [w, x, y, z]."""
    w, x, y, z = q
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def quat_exp(phi: jax.Array) -> jax.Array:
    """Unit quaternion of the rotation vector phi (3,) [rad].

    Uses sin(a/2)/a with a = |phi| through a Taylor branch near zero, so that
    value and gradient are finite at phi = 0 (no NaN from the norm).
    """
    a2 = jnp.dot(phi, phi)
    small = a2 < 1e-8
    safe = jnp.where(small, 1.0, a2)
    a = jnp.sqrt(safe)
    half_sinc = jnp.where(small, 0.5 - a2 / 48.0, jnp.sin(a / 2) / a)
    cos_half = jnp.where(small, 1.0 - a2 / 8.0, jnp.cos(a / 2))
    return jnp.concatenate([cos_half[None], half_sinc * phi])


def quat_normalize(q: jax.Array) -> jax.Array:
    return q / jnp.sqrt(jnp.dot(q, q))


def quat_rate(quat: jax.Array, omega: jax.Array) -> jax.Array:
    """dq/dt (4,) for a world-frame angular velocity omega (3,): q' = 0.5 [0, w] * q."""
    return 0.5 * quat_multiply(jnp.concatenate([jnp.zeros(1, omega.dtype), omega]), quat)


def dexp_inv(phi: jax.Array, omega: jax.Array) -> jax.Array:
    """phi' for R = exp(phi) R_0 and a world-frame omega, to third order in phi
    (enough for a 4th-order Munthe-Kaas step)."""
    c = jnp.cross(phi, omega)
    return omega - 0.5 * c + jnp.cross(phi, c) / 12.0




def quat_conjugate(q: jax.Array) -> jax.Array:
    """Conjugate (inverse of a unit quaternion) (4,)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_log_local(q: jax.Array, q_op: jax.Array) -> jax.Array:
    """phi (3,) with q = exp(phi) (x) q_op to first order: 2 vec(q (x) conj(q_op)) / w."""
    dq = quat_multiply(q, quat_conjugate(q_op))
    return 2.0 * dq[1:] / dq[0]


def quat_retract(phi: jax.Array, q_op: jax.Array) -> jax.Array:
    """q = exp(phi) (x) q_op (4,)."""
    return quat_multiply(quat_exp(phi), q_op)


def identity_quaternion(dtype=None) -> jax.Array:
    """[1, 0, 0, 0] (4,)."""
    return jnp.array([1.0, 0.0, 0.0, 0.0], dtype)


__all__ = ["dexp_inv", "identity_quaternion", "quat_conjugate", "quat_exp", "quat_log_local",
           "quat_multiply", "quat_normalize", "quat_rate", "quat_retract", "quat_to_rotation"]
