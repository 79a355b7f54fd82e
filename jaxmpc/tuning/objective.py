"""The tuning objective: parameters <-> gains, the per-variant loss, its aggregate
(mean or CVaR) and its exact gradient over a batch of variants."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import pid
from jaxmpc import rollout as rollout_mod
from jaxmpc.core.pytree import all_finite
from jaxmpc.rollout import LoopConfig, Scenario
from jaxmpc.tuning.settings import Layout, LossWeights, Objective, Setup

# ------------------------------------------------------------------ parameters


def _floor(name: str, kp: np.ndarray, Ts: float) -> np.ndarray:
    if name == "kd":
        return np.where(kp > 0, kp * Ts, 1e-6)
    if name == "tau_f":
        return np.full_like(kp, Ts)
    if name == "ki":
        return np.where(kp > 0, kp * 1.0, 1e-3)
    return np.full_like(kp, 1e-3)


def initial_parameters(layout: Layout, gains: pid.PIDGains, Hp: float | None, Ts: float,
                       dtype=None) -> dict:
    """theta (dict of arrays) at the given gains / horizon (see the module docstring).

    Args:
      layout: what is tuned.
      gains: PIDGains with scalar or (n,) entries.
      Hp: starting horizon (when "hp" is tuned).
      Ts: control period [s] (for the zero-gain floors).
    """
    dtype = dtype or jnp.result_type(float)
    n = layout.n_joints
    kp = np.broadcast_to(np.asarray(gains.kp, np.float64), (n,))
    theta = {}
    for name in layout.gains:
        value = np.broadcast_to(np.asarray(getattr(gains, name), np.float64), (n,)).copy()
        floor = _floor(name, kp, Ts)
        value = np.where(value > 0, value, floor)
        if not layout.per_joint:
            value = np.exp(np.mean(np.log(value)))[None]
        theta[f"log_{name}"] = jnp.asarray(np.log(value), dtype)
    if layout.tunes_hp:
        hp = float(Hp)
        theta["log_hp_minus_1"] = jnp.asarray(np.log(max(hp - 1.0, 0.1)), dtype)
    return theta


def parameters_to_controls(theta: dict, layout: Layout, base_gains: pid.PIDGains, base_hp):
    """(PIDGains with (n,) entries, Hp) from theta; untuned values come from the base."""
    n = layout.n_joints
    fields = {}
    for name in pid.PIDGains._fields:
        base = jnp.broadcast_to(jnp.asarray(getattr(base_gains, name)), (n,))
        key = f"log_{name}"
        fields[name] = jnp.broadcast_to(jnp.exp(theta[key]), (n,)) if key in theta else base
    gains = pid.PIDGains(**fields)
    hp = 1.0 + jnp.exp(theta["log_hp_minus_1"]) if "log_hp_minus_1" in theta else base_hp
    return gains, hp


# ------------------------------------------------------------------ loss


def variant_loss(cfg: LoopConfig, scenario: Scenario, weights: LossWeights = LossWeights()):
    """(loss (), diverged () bool, metrics) of one unbatched scenario (see module docstring)."""
    m = rollout_mod.rollout(cfg, scenario)
    base = weights.sse * m.sse
    if weights.current:
        base = base + weights.current * jnp.sum(m.rms_current**2)
    if weights.du:
        base = base + weights.du * jnp.sum(m.rms_du**2)
    if weights.overshoot:
        base = base + weights.overshoot * jnp.sum(m.overshoot**2)
    base = jnp.nan_to_num(base, nan=0.0, posinf=0.0)
    loss = jnp.where(m.diverged, base + weights.penalty(cfg), base)
    return loss, m.diverged, m


def aggregate(losses: jax.Array, objective: Objective = Objective()) -> jax.Array:
    """Mean or CVaR_alpha (mean of the worst alpha fraction) of losses (N,)."""
    if objective.kind == "mean":
        return jnp.mean(losses)
    N = losses.shape[0]
    k = objective.alpha * N
    worst = -jnp.sort(-losses)
    w = jnp.clip(k - jnp.arange(N, dtype=losses.dtype), 0.0, 1.0)
    return jnp.sum(w * worst) / k


def with_controls(sc: Scenario, gains, hp) -> Scenario:
    return sc._replace(pid=gains, mpc=sc.mpc._replace(Hp=jnp.asarray(hp, sc.mpc.Hp.dtype)))


def objective_value(setup: Setup, theta: dict, batch: Scenario, base_gains, base_hp):
    """The objective (scalar) at theta over a batched Scenario (for finite differences)."""
    gains, hp = parameters_to_controls(theta, setup.layout, base_gains, base_hp)
    losses, _, _ = jax.vmap(lambda sc: variant_loss(setup.cfg, with_controls(sc, gains, hp),
                                                    setup.weights))(batch)
    return aggregate(losses, setup.objective)


def objective_and_grad(setup: Setup, theta: dict, batch: Scenario, base_gains, base_hp):
    """(objective, gradient dict, aux) at theta; aux = dict(losses (N,), diverged (N,),
    dropped (N,) per-variant gradients dropped as non-finite, min_tension (N,) [N])."""

    def one(th, sc):
        gains, hp = parameters_to_controls(th, setup.layout, base_gains, base_hp)
        loss, div, m = variant_loss(setup.cfg, with_controls(sc, gains, hp), setup.weights)
        return loss, (div, jax.lax.stop_gradient(m.min_tension))

    (losses, (diverged, min_tension)), grads = jax.vmap(
        jax.value_and_grad(one, has_aux=True), in_axes=(None, 0))(theta, batch)
    finite = jax.vmap(lambda g: all_finite(g))(grads)
    usable = finite & ~diverged
    weights = jax.grad(lambda l: aggregate(l, setup.objective))(losses)
    weights = jnp.where(usable, weights, 0.0)
    grad = jax.tree_util.tree_map(
        lambda g: jnp.tensordot(weights, jnp.where(
            usable.reshape((-1,) + (1,) * (g.ndim - 1)), g, 0.0), axes=1), grads)
    value = aggregate(losses, setup.objective)
    return value, grad, dict(losses=losses, diverged=diverged, dropped=~finite & ~diverged,
                             min_tension=min_tension)
