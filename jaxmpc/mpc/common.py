"""Helpers the closed-form and general laws share (dtypes, horizon clipping and
masking, currents from accelerations)."""

from __future__ import annotations


import jax.numpy as jnp



# ----------------------------------------------------------------- helpers


def float_dtype(*xs):
    dt = jnp.result_type(*xs)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.result_type(float)
    return dt


def clip_horizon(Hp, dtype, lo: float = 1.0, hi: float | None = None):
    """Hp as `dtype`, clipped into [lo, hi] with jnp.where (full gradient at the bounds)."""
    Hp = jnp.asarray(Hp, dtype)
    Hp = jnp.where(Hp < lo, jnp.asarray(lo, dtype), Hp)
    if hi is not None:
        Hp = jnp.where(Hp > hi, jnp.asarray(hi, dtype), Hp)
    return Hp


def currents(M, h_n, K_tau, accel):
    """u = K_tau^-1 (h_N + M a) [A] for a diagonal K_tau."""
    return (h_n + M @ accel) / jnp.diagonal(K_tau)


def clip_current(u, u_max):
    if u_max is None:
        return u
    return jnp.clip(u, -u_max, u_max)

def horizon_mask(Hp, Hp_max: int, dtype, lo: int = 1):
    """(n (Hp_max,) = 1..Hp_max, mask (Hp_max,) = [n <= clip(Hp, lo, Hp_max)])."""
    steps = jnp.arange(1, Hp_max + 1, dtype=dtype)
    Hp = clip_horizon(Hp, dtype, lo=float(lo), hi=float(Hp_max))
    return steps, (steps <= Hp).astype(dtype)
