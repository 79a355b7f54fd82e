"""Gradient-based autotuning through the differentiable closed loop (optax).

The paper tuned its PID "by minimizing the square norm of the error of the
motors summed over the entire trajectories". `tune` does that by gradient
descent through `jaxmpc.rollout.rollout`, over a batch of plant variants, from
many starts at once.

Loss of one variant (a scalar, never NaN):
    L = w_sse * sse + w_current * sum_j rms_current_j^2 + w_du * sum_j rms_du_j^2
        + w_overshoot * sum_j overshoot_j^2                       (not diverged)
    L = (the same, over the steps before divergence) + P           (diverged)
with `Metrics.sse` the paper's criterion (summed squared joint tracking error
[rad^2 or (rad/s)^2]). The default divergence penalty is
P = max(w_sse, 1) * n_steps * n_joints * bound^2: at least the largest sse a
run that stays inside the divergence bound can reach, so a diverged variant
scores worse than any surviving one. A diverged variant contributes its
penalty to the objective but no gradient (the gradient of its truncated sse
points the wrong way: diverging earlier lowers it).

Objective over a batch of N variants (payloads, model mismatch, noise seeds):
the mean, or CVaR_alpha, the mean of the worst alpha-fraction of the losses
(exact discrete form: the sorted losses weighted min(1, max(0, alpha N - j))
/ (alpha N), j = 0, 1, ... from the worst; alpha = 1 is the mean, alpha <= 1/N
the worst variant).

Parameterisation (the optimiser sees `theta`, a dict of arrays):
    kp, ki, kd = exp(theta["log_kp"]), ...          per joint (n,) or shared (1,)
    tau_f = exp(theta["log_tau_f"])                  derivative filter [s]
    Hp = 1 + exp(theta["log_hp_minus_1"])            real horizon of the closed-form MPC
Log-gains keep the gains positive and make Adam's steps relative. A tuned gain
that starts at exactly 0 starts instead at a small floor (kd: kp Ts, tau_f: Ts,
ki: kp x 1 s^-1, kp: 1e-3). Hp enters the closed-form laws only through P1,
P2, P3 (position) or 1 + 2 Hp (velocity), so it has a gradient; it is rounded
at the end and checked against an exhaustive sweep over the integers.

Multi-start: `starts` copies of theta run at once under `jax.vmap`; start 0
is the starting point itself, the others add N(0, spread^2) to its log-gains
(drawn from PRNGKey(seed)). Each start keeps its best evaluated point; the
best over starts is returned. The learning rate lives in the optax state
(`optax.inject_hyperparams`), so changing it does not recompile.

Gradients: reverse mode. Per variant, `jax.value_and_grad` under `jax.vmap`;
a non-finite per-variant gradient is dropped (counted in `dropped_gradients`);
the variants' gradients are combined with the objective's weights
(d objective / d L_i), so the mean and CVaR get the exact gradient. If the
combined gradient of a start is still not finite, that start skips the step
(its parameters and optimiser state are kept; counted in `skipped_steps`).
Clipping (`optax.clip_by_global_norm`) precedes the optimiser; float64 is an
option (`dtype`). Quantised encoders (`LoopConfig.quantize=True`) pass the
gradient straight through (`jaxmpc.sensors.quantize`).

Divergence guard: a step that lands where more variants diverge than at the
start's best point, or where the objective exceeds `reject_factor` (3) x its
best, is undone: the start returns to its best point and halves its step
scale (`rejected_steps`). Without it, Adam walks off the stability cliff that
bounds the aggressive gains the sse prefers, and stays there (a diverged
variant has no gradient).

Memory (XLA temporaries of jit(grad(loss)) for one 500-step = 1 s robot
position rollout, from `memory_report` / `compiled.memory_analysis()`):
                      no checkpoint   jax.checkpoint on the scan body
    PID, float32         11.7 MB          0.18 MB
    PID, float64         23.2 MB          0.30 MB
    MPC (real H_p), f32  16.2 MB          0.22 MB
    MPC (real H_p), f64  32.2 MB          0.36 MB
    PID, f32, 8 variants 92.9 MB          1.13 MB
It grows linearly in steps x variants x starts without checkpointing (the
residuals of every step are stored); with it, only the carry of every step is
stored and the body is recomputed in the backward pass (about one extra
forward pass). `tune` turns on `LoopConfig.checkpoint` when the loop config
has that field.

Example:
    >>> from jaxmpc import rollout as R, tuning
    >>> cfg = R.LoopConfig(plant="pendulum", task="velocity", controller="pid", duration=1.0)
    >>> batch, table = tuning.make_variants(cfg, payloads=[0.0, 0.05, 0.1])
    >>> result = tuning.tune(cfg, batch, steps=50, starts=4, seed=0)
    >>> result.gains.kp, result.loss, result.initial_loss
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import inspect
import json
import math
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxmpc import control, pid, rollout as rollout_mod
from jaxmpc.rollout import LoopConfig, Scenario

GAIN_NAMES = ("kp", "ki", "kd", "tau_f", "kb")
TUNABLE = GAIN_NAMES + ("hp",)
OBJECTIVES = ("mean", "cvar")
SCHEDULES = ("constant", "cosine")
DTYPES = ("float32", "float64")
PENDULUM_PAYLOAD_ARM = 0.30
"""Distance from the pivot of a pendulum payload (a point mass at the rod's tip) [m]."""


# ------------------------------------------------------------------ settings


@dataclass(frozen=True)
class LossWeights:
    """Weights of the per-variant loss (hashable; static under jit).

    Attributes:
      sse: weight of Metrics.sse [1/rad^2 or 1/(rad/s)^2 of the result].
      current: weight of sum_j rms_current_j^2 [1/A^2].
      du: weight of sum_j rms_du_j^2 [1/A^2].
      overshoot: weight of sum_j overshoot_j^2.
      divergence_penalty: added to a diverged variant's loss; None = the
        automatic bound sse * n_steps * n_joints * bound^2.
    """

    sse: float = 1.0
    current: float = 0.0
    du: float = 0.0
    overshoot: float = 0.0
    divergence_penalty: float | None = None

    def penalty(self, cfg: LoopConfig) -> float:
        if self.divergence_penalty is not None:
            return float(self.divergence_penalty)
        return max(self.sse, 1.0) * cfg.n_steps * cfg.n_joints * cfg.bound**2

    def describe(self) -> str:
        terms = [f"{self.sse:g}*sse"]
        for name, label in (("current", "sum rms_current^2"), ("du", "sum rms_du^2"),
                            ("overshoot", "sum overshoot^2")):
            w = getattr(self, name)
            if w:
                terms.append(f"{w:g}*{label}")
        return " + ".join(terms)


@dataclass(frozen=True)
class Objective:
    """How variant losses combine: kind "mean" or "cvar" (mean of the worst
    `alpha` fraction, 0 < alpha <= 1)."""

    kind: str = "mean"
    alpha: float = 0.25

    def __post_init__(self):
        if self.kind not in OBJECTIVES:
            raise ValueError(f"objective.kind: got {self.kind!r}; expected one of {OBJECTIVES}")
        if not (isinstance(self.alpha, (int, float)) and 0 < self.alpha <= 1):
            raise ValueError(f"objective.alpha: got {self.alpha!r}; expected a number in (0, 1]")


@dataclass(frozen=True)
class Layout:
    """Which parameters are tuned (static): names from TUNABLE, per joint or shared."""

    names: tuple[str, ...]
    per_joint: bool
    n_joints: int

    @property
    def gains(self) -> tuple[str, ...]:
        return tuple(n for n in self.names if n != "hp")

    @property
    def tunes_hp(self) -> bool:
        return "hp" in self.names


@dataclass(frozen=True)
class OptimizerSpec:
    """An optax transformation by name (or a GradientTransformation), with
    clipping by global norm first (`clip_norm` None or 0 disables it), and the
    divergence guard's `reject_factor` (see `_step`; inf disables the objective
    test, not the divergence test). `schedule` "cosine" multiplies every update
    by `optax.cosine_decay_schedule(1, decay_steps)` of the number of updates
    applied so far, 0.5 (1 + cos(pi k / decay_steps)) (for optax's optimisers,
    whose update is proportional to the learning rate, a cosine learning-rate
    decay; rejected and skipped steps do not advance it). The whole chain is
    wrapped in `optax.apply_if_finite`: a non-finite gradient yields a zero
    update and leaves the inner state unchanged (its `notfinite_count` counts
    the skipped steps)."""

    name: Any = "adam"
    clip_norm: float | None = 1.0
    options: tuple[tuple[str, Any], ...] = ()
    reject_factor: float = 3.0
    schedule: str = "constant"
    decay_steps: int = 1

    def build(self, learning_rate=1.0) -> optax.GradientTransformation:
        """The transformation. The learning rate is injected into the optax state
        (`optax.inject_hyperparams`), so it is data: changing it does not
        recompile. Only `init` reads `learning_rate`; `update` reads the state."""
        if isinstance(self.name, str):
            options = dict(self.options)
            static = tuple(k for k, v in options.items() if isinstance(v, bool))
            tx = optax.inject_hyperparams(_optax_constructor(self.name), static_args=static)(
                learning_rate=learning_rate, **options)
        else:
            tx = self.name
        if self.clip_norm:
            tx = optax.chain(optax.clip_by_global_norm(self.clip_norm), tx)
        if self.schedule == "cosine":
            tx = optax.chain(tx, optax.scale_by_schedule(
                optax.cosine_decay_schedule(1.0, max(int(self.decay_steps), 1))))
        return optax.apply_if_finite(tx, max_consecutive_errors=2**30)


def _optax_constructor(name: str, field: str = "optimizer.name") -> Callable:
    ctor = getattr(optax, name, None) if isinstance(name, str) and not name.startswith("_") else None
    if ctor is None or not callable(ctor):
        raise ValueError(f"{field}: got {name!r}; expected the name of an optax optimiser "
                         "(e.g. 'adam', 'adamw', 'sgd', 'lion')")
    try:
        params = inspect.signature(ctor).parameters
    except (TypeError, ValueError):
        params = {}
    if "learning_rate" not in params:
        raise ValueError(f"{field}: got {name!r}; optax.{name} takes no learning_rate "
                         "(expected an optimiser such as 'adam', 'sgd', 'lion')")
    return ctor


@dataclass(frozen=True)
class _Setup:
    """Everything static about one tuning problem (the jit cache key)."""

    cfg: LoopConfig
    layout: Layout
    weights: LossWeights
    objective: Objective
    optimizer: OptimizerSpec
    constraints: Any = None  # jaxmpc.constraints.Constraints or None (rejection test)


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


def _with_controls(sc: Scenario, gains, hp) -> Scenario:
    return sc._replace(pid=gains, mpc=sc.mpc._replace(Hp=jnp.asarray(hp, sc.mpc.Hp.dtype)))


def objective_value(setup: _Setup, theta: dict, batch: Scenario, base_gains, base_hp):
    """The objective (scalar) at theta over a batched Scenario (for finite differences)."""
    gains, hp = parameters_to_controls(theta, setup.layout, base_gains, base_hp)
    losses, _, _ = jax.vmap(lambda sc: variant_loss(setup.cfg, _with_controls(sc, gains, hp),
                                                    setup.weights))(batch)
    return aggregate(losses, setup.objective)


def objective_and_grad(setup: _Setup, theta: dict, batch: Scenario, base_gains, base_hp):
    """(objective, gradient dict, aux) at theta; aux = dict(losses (N,), diverged (N,),
    dropped (N,) per-variant gradients dropped as non-finite, min_tension (N,) [N])."""

    def one(th, sc):
        gains, hp = parameters_to_controls(th, setup.layout, base_gains, base_hp)
        loss, div, m = variant_loss(setup.cfg, _with_controls(sc, gains, hp), setup.weights)
        return loss, (div, jax.lax.stop_gradient(m.min_tension))

    (losses, (diverged, min_tension)), grads = jax.vmap(
        jax.value_and_grad(one, has_aux=True), in_axes=(None, 0))(theta, batch)
    finite = jax.vmap(lambda g: _tree_all_finite(g))(grads)
    usable = finite & ~diverged
    weights = jax.grad(lambda l: aggregate(l, setup.objective))(losses)
    weights = jnp.where(usable, weights, 0.0)
    grad = jax.tree_util.tree_map(
        lambda g: jnp.tensordot(weights, jnp.where(
            usable.reshape((-1,) + (1,) * (g.ndim - 1)), g, 0.0), axes=1), grads)
    value = aggregate(losses, setup.objective)
    return value, grad, dict(losses=losses, diverged=diverged, dropped=~finite & ~diverged,
                             min_tension=min_tension)


def _tree_all_finite(tree) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


# ------------------------------------------------------------------ jitted kernels


class TrainState(NamedTuple):
    """Per-start optimiser state (every leaf has a leading start axis under vmap).

    Attributes:
      theta: the current parameters; opt_state: the optax state.
      best_theta, best_value: the best evaluated point and its objective.
      best_diverged: how many variants diverged at the best point.
      scale: step-size multiplier (halved at each rejected step).
    """

    theta: dict
    opt_state: Any
    best_theta: dict
    best_value: jax.Array
    best_diverged: jax.Array
    scale: jax.Array


@functools.partial(jax.jit, static_argnames=("setup",))
def _init_states(setup: _Setup, thetas, learning_rate) -> TrainState:
    starts = jax.tree_util.tree_leaves(thetas)[0].shape[0]
    dtype = jax.tree_util.tree_leaves(thetas)[0].dtype
    tx = setup.optimizer.build(jnp.asarray(learning_rate, dtype))
    return TrainState(thetas, jax.vmap(tx.init)(thetas), thetas,
                      jnp.full(starts, jnp.inf, dtype), jnp.full(starts, jnp.iinfo(jnp.int32).max,
                                                                 jnp.int32),
                      jnp.ones(starts, dtype))


def _violates(setup: _Setup, theta, batch, base_gains, base_hp, aux) -> jax.Array:
    """() bool: theta breaks setup.constraints on some variant (tension floor,
    divergence, and when `check_rho` the spectral radius at the hold)."""
    c = setup.constraints
    bad = jnp.min(aux["min_tension"]) < c.tension_floor
    if not c.allow_divergence:
        bad = bad | jnp.any(aux["diverged"])
    if c.check_rho:
        from jaxmpc import constraints as constraints_mod

        gains, hp = parameters_to_controls(jax.lax.stop_gradient(theta), setup.layout,
                                           base_gains, base_hp)
        rho = jax.vmap(lambda sc: constraints_mod.rho_of(
            setup.cfg.replace(checkpoint=False), _with_controls(sc, gains, hp)))(batch)
        bad = bad | ~(jnp.max(rho) <= c.rho_max)
    return bad


@functools.partial(jax.jit, static_argnames=("setup",))
def _step(setup: _Setup, state: TrainState, batch, base_gains, base_hp):
    """Evaluates every start at its current theta, then takes one step.

    Per start: a point with more diverged variants than the best point, an
    objective above `reject_factor` x best, or (with `setup.constraints`) a
    point that breaks a constraint, is rejected: the start returns to its best
    point and its step scale halves (its optax state is kept). A start with no
    feasible point yet keeps stepping from an infeasible one, recording no best
    (its best stays inf until it finds a feasible point). A non-finite
    gradient skips the step (`optax.apply_if_finite`). Otherwise the clipped
    (scheduled) optax update, times the scale, is applied.
    """
    tx = setup.optimizer.build()
    factor = setup.optimizer.reject_factor

    def one(st: TrainState):
        theta = st.theta
        value, grad, aux = objective_and_grad(setup, theta, batch, base_gains, base_hp)
        n_div = jnp.sum(aux["diverged"]).astype(jnp.int32)
        finite = _tree_all_finite(grad) & jnp.isfinite(value)
        infeasible = jnp.zeros((), bool)
        if setup.constraints is not None:
            infeasible = _violates(setup, theta, batch, base_gains, base_hp, aux)
        # An infeasible point is undone once the start has a feasible best; before
        # that (an infeasible start) the start keeps stepping, but records no best.
        has_best = jnp.isfinite(st.best_value)
        reject = ((n_div > st.best_diverged) | (value > factor * st.best_value)
                  | (infeasible & has_best))
        better = ~reject & ~infeasible & (value < st.best_value)
        pick = lambda c, a, b: jax.tree_util.tree_map(  # noqa: E731
            lambda x, y: jnp.where(c, x, y), a, b)
        best_theta = pick(better, theta, st.best_theta)
        best_value = jnp.where(better, value, st.best_value)
        best_div = jnp.where(better, n_div, st.best_diverged)
        info = dict(value=value, diverged=n_div, dropped=jnp.sum(aux["dropped"]),
                    skipped=~reject & ~finite, rejected=reject, infeasible=infeasible,
                    grad_norm=optax.tree.norm(pick(finite, grad, jax.tree_util.tree_map(
                        jnp.zeros_like, grad))))
        # apply_if_finite: a non-finite gradient gives a zero update and keeps the inner state.
        updates, opt_state = tx.update(grad, st.opt_state, theta)
        stepped = optax.apply_updates(theta, jax.tree_util.tree_map(
            lambda u: (st.scale * u).astype(u.dtype), updates))
        move = ~reject
        new_theta = pick(move, stepped, st.best_theta)
        new_opt = pick(move, opt_state, st.opt_state)
        scale = jnp.where(reject, 0.5 * st.scale, st.scale)
        return TrainState(new_theta, new_opt, best_theta, best_value, best_div, scale), info

    return jax.vmap(one)(state)


# ------------------------------------------------------------------ the API


class TuneResult(NamedTuple):
    """What `tune` returns.

    Attributes:
      gains: the best PIDGains, numpy (n,) each (the base gains if only hp is tuned).
      hp: the tuned horizon rounded (and checked against the integer sweep), or None.
      hp_real: the real-valued tuned horizon, or None.
      hp_check: dict(values, losses, best, rounded, agree) of the integer sweep, or None.
      loss: best objective found; initial_loss: objective at the starting point (start 0).
      theta: best parameters (dict of numpy arrays); start: the start that found them.
      history: (steps + 1, starts) objective of every start at every iterate.
      final_losses: (starts,) best objective of each start.
      skipped_steps: (starts,) steps skipped for a non-finite gradient.
      rejected_steps: (starts,) steps rejected by the divergence guard (the start
        went back to its best point and halved its step).
      dropped_gradients: per-variant gradients dropped as non-finite (total).
      diverged_evaluations: (variant, iterate) evaluations that diverged (total).
      grad_norms: (steps, starts) global gradient norm before clipping.
      times: (steps + 1,) wall time since the first step started [s] (after compile).
      compile_time: seconds of the first (compiling) step.
      setup: the static settings (cfg, layout, weights, objective, optimizer).
      seed: the multi-start seed; learning_rate: the optimiser's.
    """

    gains: pid.PIDGains
    hp: float | None
    hp_real: float | None
    hp_check: dict | None
    loss: float
    initial_loss: float
    theta: dict
    start: int
    history: np.ndarray
    final_losses: np.ndarray
    skipped_steps: np.ndarray
    rejected_steps: np.ndarray
    dropped_gradients: int
    diverged_evaluations: int
    grad_norms: np.ndarray
    times: np.ndarray
    compile_time: float
    setup: _Setup
    seed: int
    learning_rate: float
    infeasible_steps: np.ndarray | None = None
    """(starts,) steps rejected because the point broke setup.constraints."""


def _is_batched(sc: Scenario) -> bool:
    key = jnp.asarray(sc.key)
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key.ndim == 1
    return key.ndim == 2


def as_batch(scenario: Scenario) -> Scenario:
    """A batched Scenario (leading axis on every leaf): unchanged if already batched."""
    if _is_batched(scenario):
        return scenario
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], scenario)


def cast(tree, dtype):
    """Casts the floating leaves of a pytree to `dtype` (keys and integers untouched)."""
    if dtype is None:
        return tree

    def one(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(one, tree)


def _resolve_dtype(dtype):
    if dtype is None:
        return None
    name = jnp.dtype(dtype).name
    if name not in DTYPES:
        raise ValueError(f"dtype: got {dtype!r}; expected one of {DTYPES}")
    if name == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("dtype: 'float64' needs jax_enable_x64 (call "
                         "jax.config.update('jax_enable_x64', True) before building anything)")
    return jnp.dtype(name)


def with_checkpoint(cfg: LoopConfig, checkpoint: bool = True) -> LoopConfig:
    """cfg with `checkpoint` set when LoopConfig has that field (else cfg unchanged)."""
    if "checkpoint" in {f.name for f in dataclasses.fields(LoopConfig)}:
        return cfg.replace(checkpoint=checkpoint)
    return cfg


def _check_tunable(cfg: LoopConfig, names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise ValueError("tunable: expected at least one of " + ", ".join(TUNABLE))
    for n in names:
        if n not in TUNABLE:
            raise ValueError(f"tunable: got {n!r}; expected names from {TUNABLE}")
    if len(set(names)) != len(names):
        raise ValueError(f"tunable: got duplicate names in {names!r}")
    if cfg.controller == "pid" and "hp" in names:
        raise ValueError("tunable: 'hp' needs controller 'mpc'")
    if cfg.controller == "mpc" and set(names) != {"hp"}:
        raise ValueError(f"tunable: got {names!r}; for controller 'mpc' only 'hp' can be tuned")
    if cfg.controller == "mpc" and cfg.Hc is not None:
        raise ValueError("tunable: a real-valued 'hp' needs the closed-form laws (Hc = None); "
                         "the general solver masks the horizon (no gradient)")
    if cfg.controller == "mpc" and cfg.reference == "preview":
        raise ValueError("tunable: a real-valued 'hp' needs reference 'linear'; the preview laws "
                         "mask the horizon (no gradient)")
    return tuple(n for n in TUNABLE if n in names)


def tune(
    cfg: LoopConfig,
    scenario_or_batch: Scenario,
    *,
    tunable: Sequence[str] | None = None,
    per_joint: bool = True,
    gains: pid.PIDGains | None = None,
    hp: float | None = None,
    loss: LossWeights = LossWeights(),
    objective: str | Objective = "mean",
    alpha: float = 0.25,
    optimizer: str | optax.GradientTransformation = "adam",
    learning_rate: float = 0.05,
    clip_norm: float | None = 1.0,
    optimizer_options: dict | None = None,
    reject_factor: float = 3.0,
    schedule: str = "constant",
    steps: int = 100,
    starts: int = 1,
    spread: float = 0.3,
    seed: int = 0,
    dtype=None,
    checkpoint: bool = True,
    hp_check: tuple[int, int] | None = (1, None),
    hp_tie_rtol: float = 1e-3,
    callback: Callable[[int, np.ndarray], None] | None = None,
    start_gains: Sequence[pid.PIDGains] | None = None,
    start_hps: Sequence[float] | None = None,
    constraints: Any = None,
) -> TuneResult:
    """Tunes PID gains (or the MPC's real H_p) by gradient descent through the loop.

    Args:
      cfg: the loop (static); cfg.controller "pid" tunes gains, "mpc" tunes "hp".
      scenario_or_batch: a Scenario, or a batch with a leading variant axis on
        every leaf (`make_variants`); the tuned values replace its pid / mpc.Hp.
      tunable: names from ("kp", "ki", "kd", "tau_f") or ("hp",); default
        kp, ki, kd for a PID (kp, ki when the starting kd is 0) and hp for the MPC.
      per_joint: one gain per joint (True) or one shared by all joints.
      gains: starting PIDGains (default: the batch's first variant's).
      hp: starting horizon (default: the batch's first variant's).
      loss: LossWeights; objective: "mean" or "cvar" (with `alpha`) or an Objective.
      optimizer: an optax constructor name ("adam", "sgd", "adamw", "lion", ...)
        called with learning_rate and `optimizer_options`, or a
        GradientTransformation; clip_norm: clip_by_global_norm first (None: off).
      reject_factor: the divergence guard: a step that lands where more
        variants diverge than at the start's best point, or where the objective
        exceeds reject_factor x best, is undone (back to the best point, step
        scale halved); inf keeps only the divergence test.
      schedule: "constant" or "cosine" (the step decays to 0 at the last step).
      steps: optimiser steps; starts: starts run at once under vmap. Start 0 is
        the starting point; the others perturb its theta by N(0, spread^2)
        (log-space) drawn from PRNGKey(seed).
      dtype: None (the batch's), "float32" or "float64" (needs jax_enable_x64).
      checkpoint: jax.checkpoint the scan body (when LoopConfig supports it).
      hp_check: (lo, hi) integer range of the exhaustive H_p sweep run when hp
        is tuned (hi None = cfg.hp_max); None skips it.
      hp_tie_rtol: the rounded H_p agrees with the sweep when its objective is
        within this relative tolerance of the sweep's best.
      callback: called as callback(step, best (starts,)) each step, with each
        start's best accepted objective so far (non-increasing per start).
      start_gains, start_hps: explicit starting points (multi-start from the
        best points of a screening, `jaxmpc.search`): one start per entry
        (the two lists, when both given, have equal lengths); then `starts`
        and `spread` are ignored, and start 0 is the first entry.
      constraints: a `jaxmpc.constraints.Constraints`: a step landing on a
        point that breaks it is rejected like a diverging one (see `_step`).
    Returns:
      TuneResult. Reproducible: the same inputs and seed give the same result.
    """
    dtype = _resolve_dtype(dtype)
    batch = cast(as_batch(scenario_or_batch), dtype)
    if cfg.traces:
        cfg = cfg.replace(traces=False)
    cfg = with_checkpoint(cfg, checkpoint)
    first = jax.tree_util.tree_map(lambda x: x[0], batch)
    base_gains = first.pid if gains is None else gains
    base_gains = pid.PIDGains(*(jnp.broadcast_to(jnp.asarray(g, first.model.mass.dtype),
                                                 (cfg.n_joints,)) for g in base_gains))
    pid.check_gains(base_gains)
    base_hp = jnp.asarray(first.mpc.Hp if hp is None else hp, first.mpc.Hp.dtype)
    if tunable is None:
        if cfg.controller == "mpc":
            tunable = ("hp",)
        else:
            tunable = ("kp", "ki") if float(jnp.max(base_gains.kd)) == 0 else ("kp", "ki", "kd")
    names = _check_tunable(cfg, tunable)
    if isinstance(objective, str):
        objective = Objective(objective, alpha)
    for field, value, ok in (("steps", steps, isinstance(steps, int) and steps >= 0),
                             ("starts", starts, isinstance(starts, int) and starts >= 1),
                             ("spread", spread, spread >= 0),
                             ("learning_rate", learning_rate, learning_rate > 0)):
        if not ok:
            raise ValueError(f"{field}: got {value!r}; out of range")
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: got {schedule!r}; expected one of {SCHEDULES}")
    opt = OptimizerSpec(optimizer, clip_norm, tuple(sorted((optimizer_options or {}).items())),
                        float(reject_factor), schedule, max(int(steps), 1))
    opt.build(learning_rate)  # fails now on bad names or options
    layout = Layout(names, bool(per_joint), cfg.n_joints)
    setup = _Setup(cfg, layout, loss, objective, opt, constraints)

    fdtype = first.model.mass.dtype
    if start_gains is not None or start_hps is not None:
        count = len(start_gains) if start_gains is not None else len(start_hps)
        if start_gains is not None and start_hps is not None and len(start_hps) != count:
            raise ValueError(f"start_hps: got {len(start_hps)} values; expected {count} "
                             "(one per start_gains entry)")
        if count < 1:
            raise ValueError("start_gains / start_hps: expected at least one starting point")
        points = []
        for i in range(count):
            g = base_gains if start_gains is None else pid.PIDGains(*(
                jnp.broadcast_to(jnp.asarray(x, fdtype), (cfg.n_joints,)) for x in start_gains[i]))
            h = float(base_hp) if start_hps is None else float(start_hps[i])
            points.append(initial_parameters(layout, g, h, cfg.Ts, fdtype))
        starts = count
        thetas = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *points)
        base_gains = pid.PIDGains(*(jnp.asarray(x) for x in base_gains))
    else:
        theta0 = initial_parameters(layout, base_gains, float(base_hp), cfg.Ts, fdtype)
        key = jax.random.PRNGKey(seed)
        leaves, treedef = jax.tree_util.tree_flatten(theta0)
        keys = jax.random.split(key, len(leaves))
        stacked = []
        for leaf, k in zip(leaves, keys):
            noise = spread * jax.random.normal(k, (starts,) + leaf.shape, fdtype)
            noise = noise.at[0].set(0.0)
            stacked.append(leaf[None] + noise)
        thetas = jax.tree_util.tree_unflatten(treedef, stacked)
    state = _init_states(setup, thetas, learning_rate)

    history, norms, times = [], [], []
    skipped = np.zeros(starts, np.int64)
    rejected = np.zeros(starts, np.int64)
    infeasible = np.zeros(starts, np.int64)
    dropped = diverged_total = 0
    t_start = time.perf_counter()
    compile_time = 0.0
    for it in range(steps + 1):
        # The last call only evaluates (its update is discarded): one compiled kernel.
        state, info = _step(setup, state, batch, base_gains, base_hp)
        values = np.asarray(info["value"], np.float64)
        if it == 0:
            compile_time = time.perf_counter() - t_start
            t_start = time.perf_counter()
        times.append(time.perf_counter() - t_start)
        history.append(values)
        dropped += int(np.sum(np.asarray(info["dropped"])))
        diverged_total += int(np.sum(np.asarray(info["diverged"])))
        if it < steps:
            skipped += np.asarray(info["skipped"])
            rejected += np.asarray(info["rejected"])
            infeasible += np.asarray(info["infeasible"])
            norms.append(np.asarray(info["grad_norm"], np.float64))
        if callback is not None:
            callback(it, np.asarray(state.best_value, np.float64))
    best_loss = np.asarray(state.best_value, np.float64)
    best_theta = jax.tree_util.tree_map(np.asarray, state.best_theta)
    history = np.stack(history)
    best = int(np.argmin(best_loss))
    theta_best = jax.tree_util.tree_map(lambda x: np.asarray(x[best]), best_theta)
    gains_best, hp_best = parameters_to_controls(
        jax.tree_util.tree_map(jnp.asarray, theta_best), layout, base_gains, base_hp)
    gains_np = pid.PIDGains(*(np.asarray(g, np.float64) for g in gains_best))

    hp_round = hp_real = check = None
    if layout.tunes_hp:
        hp_real = float(hp_best)
        hp_round = float(max(1, round(hp_real)))
        if hp_check is not None:
            lo, hi = hp_check
            hi = cfg.hp_max if hi is None else hi
            values_hp = np.arange(int(lo), int(hi) + 1, dtype=np.float64)
            losses_hp = hp_sweep(cfg, batch, values_hp, loss, objective)
            ib = int(np.argmin(losses_hp))
            best_int = float(values_hp[ib])
            if lo <= hp_round <= hi:
                l_round = float(losses_hp[int(hp_round - lo)])
            else:
                l_round = float(hp_sweep(cfg, batch, np.array([hp_round]), loss, objective)[0])
            agree = l_round <= losses_hp[ib] + hp_tie_rtol * abs(losses_hp[ib])
            check = dict(values=values_hp, losses=losses_hp, best=best_int, best_loss=float(losses_hp[ib]),
                         rounded=hp_round, rounded_loss=l_round, agree=bool(agree))
            if not agree:
                hp_round = best_int
    return TuneResult(
        gains=gains_np, hp=hp_round, hp_real=hp_real, hp_check=check,
        loss=float(best_loss[best]), initial_loss=float(history[0, 0]), theta=theta_best,
        start=best, history=history, final_losses=best_loss, skipped_steps=skipped,
        rejected_steps=rejected, dropped_gradients=dropped, diverged_evaluations=diverged_total,
        grad_norms=np.stack(norms) if norms else np.zeros((0, starts)),
        times=np.asarray(times), compile_time=compile_time, setup=setup, seed=seed,
        learning_rate=float(learning_rate), infeasible_steps=infeasible)


# ------------------------------------------------------------------ evaluation


@functools.partial(jax.jit, static_argnames=("cfg", "weights", "objective"))
def _hp_sweep(cfg, weights, objective, batch, hps):
    def at(hp):
        losses, _, _ = jax.vmap(lambda sc: variant_loss(
            cfg, sc._replace(mpc=sc.mpc._replace(Hp=hp.astype(sc.mpc.Hp.dtype))), weights))(batch)
        return aggregate(losses, objective)

    return jax.vmap(at)(hps)


def hp_sweep(cfg: LoopConfig, batch: Scenario, hp_values, loss: LossWeights = LossWeights(),
             objective: Objective = Objective()) -> np.ndarray:
    """The objective at each horizon of hp_values (K,) over the batch, under vmap
    (the exhaustive integer sweep that checks a tuned real H_p). Returns (K,)."""
    if cfg.controller != "mpc":
        raise ValueError("controller: the H_p sweep needs controller 'mpc'")
    cfg = with_checkpoint(cfg.replace(traces=False), False)
    batch = as_batch(batch)
    hps = jnp.asarray(hp_values, batch.mpc.Hp.dtype)
    return np.asarray(_hp_sweep(cfg, loss, objective, batch, hps), np.float64)


@functools.partial(jax.jit, static_argnames=("cfg", "weights"))
def _evaluate(cfg, weights, batch, gains, hp):
    def one(sc):
        if gains is not None:
            sc = sc._replace(pid=gains)
        if hp is not None:
            sc = sc._replace(mpc=sc.mpc._replace(Hp=jnp.asarray(hp, sc.mpc.Hp.dtype)))
        loss, div, m = variant_loss(cfg, sc, weights)
        return dict(loss=loss, sse=m.sse, rms_error=jnp.mean(m.rms_error),
                    max_error=jnp.max(m.max_error), rms_current=jnp.mean(m.rms_current),
                    rms_du=jnp.mean(m.rms_du), overshoot=jnp.max(m.overshoot),
                    settling_time=m.settling_time, diverged=div)

    return jax.vmap(one)(batch)


def evaluate(cfg: LoopConfig, batch: Scenario, *, gains: pid.PIDGains | None = None,
             hp=None, loss: LossWeights = LossWeights()) -> dict[str, np.ndarray]:
    """Per-variant metrics (N,) of a batch, optionally with other gains / horizon.

    Returns dict of numpy arrays: loss, sse, rms_error (mean over joints),
    max_error, rms_current (mean), rms_du (mean), overshoot (max), settling_time,
    diverged.
    """
    cfg = with_checkpoint(cfg.replace(traces=False), False)
    batch = as_batch(batch)
    dtype = batch.model.mass.dtype
    if gains is not None:
        gains = pid.PIDGains(*(jnp.broadcast_to(jnp.asarray(g, dtype), (cfg.n_joints,))
                               for g in gains))
    out = _evaluate(cfg, loss, batch, gains, None if hp is None else jnp.asarray(hp, dtype))
    return {k: np.asarray(v) for k, v in out.items()}


@functools.partial(jax.jit, static_argnames=("cfg", "weights"))
def _evaluate_grid(cfg, weights, batch, hps):
    return jax.vmap(lambda hp: _evaluate(cfg, weights, batch, None, hp))(hps)


def evaluate_hp_grid(cfg: LoopConfig, batch: Scenario, hp_values, *,
                     loss: LossWeights = LossWeights()) -> dict[str, np.ndarray]:
    """`evaluate` at every horizon of hp_values (K,): dict of (K, N) arrays."""
    if cfg.controller != "mpc":
        raise ValueError("controller: the H_p grid needs controller 'mpc'")
    cfg = with_checkpoint(cfg.replace(traces=False), False)
    batch = as_batch(batch)
    hps = jnp.asarray(hp_values, batch.mpc.Hp.dtype)
    out = _evaluate_grid(cfg, loss, batch, hps)
    return {k: np.asarray(v) for k, v in out.items()}


def memory_report(cfg: LoopConfig, scenario: Scenario, checkpoint: bool) -> dict:
    """Compiles jit(grad(loss)) of one rollout with respect to log-gains (kp, ki, kd)
    and returns XLA's memory analysis [bytes] and the compile time [s]."""
    layout = Layout(("kp", "ki", "kd"), True, cfg.n_joints)
    cfg = with_checkpoint(cfg.replace(traces=False, controller="pid"), checkpoint)
    setup = _Setup(cfg, layout, LossWeights(), Objective(), OptimizerSpec())
    batch = as_batch(scenario)
    first = jax.tree_util.tree_map(lambda x: x[0], batch)
    theta = initial_parameters(layout, first.pid, 1.0, cfg.Ts, first.model.mass.dtype)
    fn = jax.jit(jax.grad(lambda th: objective_value(setup, th, batch, first.pid, first.mpc.Hp)))
    t = time.perf_counter()
    compiled = fn.lower(theta).compile()
    elapsed = time.perf_counter() - t
    ma = compiled.memory_analysis()
    return dict(checkpoint=checkpoint, supported="checkpoint" in {f.name for f in dataclasses.fields(LoopConfig)},
                n_steps=cfg.n_steps, variants=int(batch.key.shape[0]),
                temp_bytes=int(ma.temp_size_in_bytes), argument_bytes=int(ma.argument_size_in_bytes),
                output_bytes=int(ma.output_size_in_bytes), compile_s=elapsed)


# ------------------------------------------------------------------ variants


def _with_payload(cfg: LoopConfig, p, payload):
    if cfg.plant == "pendulum":
        L = PENDULUM_PAYLOAD_ARM
        mass = p.mass + payload
        com = (p.mass * p.com_distance + payload * L) / mass
        return dataclasses.replace(p, mass=mass, com_distance=com,
                                   inertia_pivot=p.inertia_pivot + payload * L * L)
    return dataclasses.replace(p, mass=p.mass + payload)


def _with_mismatch(cfg: LoopConfig, p, f):
    """Truth = nominal x factors f (4,): inertia, viscous friction, torque constant, coulomb."""
    if cfg.plant == "pendulum":
        floor = p.mass * p.com_distance**2
        return dataclasses.replace(
            p, inertia_pivot=jnp.maximum(p.inertia_pivot * f[0], floor),
            viscous_friction=p.viscous_friction * f[1], torque_constant=p.torque_constant * f[2],
            coulomb_friction=p.coulomb_friction * f[3])
    return dataclasses.replace(
        p, pulley_inertia=p.pulley_inertia * f[0], viscous_friction=p.viscous_friction * f[1],
        torque_constant=p.torque_constant * f[2], inertia_diag=p.inertia_diag * f[3])


def make_variants(
    cfg: LoopConfig,
    *,
    payloads: Sequence[float] = (0.0,),
    noise_std: float = 0.0,
    noise_seeds: int = 1,
    mismatch: float = 0.0,
    seed: int = 0,
    base: Scenario | None = None,
) -> tuple[Scenario, list[dict]]:
    """A batch of plant variants (leading axis on every leaf) and its table.

    One variant per (payload, noise seed): the truth carries the payload [kg]
    (robot: added to the end-effector mass at its CoM; pendulum: a point mass
    at PENDULUM_PAYLOAD_ARM on the rod), while the controller's model stays
    nominal. With mismatch = s > 0 the truth's inertia (robot: pulley inertia
    and, as the 4th factor, platform inertia; pendulum: link inertia), viscous
    friction, torque constant and (pendulum) Coulomb friction are scaled by
    independent factors exp(s N(0, 1)). The encoder noise std [rad] is
    noise_std, with the noise key fold_in(PRNGKey(seed), i) for variant i.
    Everything random is drawn from PRNGKey(seed).
    """
    base = rollout_mod.default_scenario(cfg) if base is None else base
    key = jax.random.PRNGKey(seed)
    k_mis, k_noise = jax.random.split(key)
    rows, scs = [], []
    i = 0
    for payload in payloads:
        for s in range(noise_seeds):
            f = np.ones(4)
            if mismatch > 0:
                f = np.exp(mismatch * np.asarray(jax.random.normal(
                    jax.random.fold_in(k_mis, i), (4,), jnp.float32), np.float64))
            dtype = base.plant.mass.dtype
            plant = _with_payload(cfg, base.plant, jnp.asarray(payload, dtype))
            plant = _with_mismatch(cfg, plant, jnp.asarray(f, dtype))
            sc = base._replace(
                plant=plant,
                sensor=base.sensor._replace(noise_std=jnp.asarray(noise_std, dtype)),
                key=jax.random.fold_in(k_noise, i))
            scs.append(sc)
            rows.append(dict(variant=i, payload=float(payload), noise_seed=s,
                             noise_std=float(noise_std), inertia_factor=float(f[0]),
                             friction_factor=float(f[1]), torque_factor=float(f[2])))
            i += 1
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *scs)
    return batch, rows


def concat_batches(*batches: Scenario) -> Scenario:
    """Concatenates batched Scenarios along the variant axis."""
    return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *batches)


# ------------------------------------------------------------------ tuned-gain files


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in np.asarray(v).tolist()) + "]" \
            if isinstance(v, np.ndarray) else "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dump_toml(tables: dict[str, dict], header: str = "") -> str:
    """A small TOML writer for flat tables of scalars, strings and arrays."""
    lines = [f"# {line}" for line in header.splitlines()]
    for name, table in tables.items():
        if lines:
            lines.append("")
        lines.append(f"[{name}]")
        for k, v in table.items():
            if v is None:
                continue
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def write_gains(path: str | Path, result: TuneResult, metadata: dict | None = None) -> Path:
    """Writes the tuned gains as TOML: a [pid] table (kp, ki, kd, tau_f, kb arrays
    per joint, and the derivative / anti_windup modes they were tuned with), an
    [mpc] table (Hp) when H_p was tuned, and [metadata]. `jaxmpc.sweep` specs
    and `jaxmpc.reproduce` read it through `[pid] gains_file = "..."`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = result.setup.cfg
    g = result.gains
    meta = dict(plant=cfg.plant, task=cfg.task, controller=cfg.controller,
                duration=cfg.duration, quantize=cfg.quantize, loss=result.setup.weights.describe(),
                objective=result.setup.objective.kind,
                alpha=result.setup.objective.alpha if result.setup.objective.kind == "cvar" else None,
                tuned=list(result.setup.layout.names), per_joint=result.setup.layout.per_joint,
                optimizer=str(result.setup.optimizer.name), learning_rate=result.learning_rate,
                schedule=result.setup.optimizer.schedule,
                seed=result.seed,
                steps=int(result.history.shape[0] - 1), starts=int(result.history.shape[1]),
                initial_loss=result.initial_loss, final_loss=result.loss,
                skipped_steps=int(np.sum(result.skipped_steps)),
                rejected_steps=int(np.sum(result.rejected_steps)),
                jax_version=jax.__version__)
    meta.update(metadata or {})
    # The modes travel with the gains: gains tuned for one derivative / anti-windup
    # mode are not the optimum of another (jaxmpc.reproduce reads them back).
    tables = {"pid": dict(kp=g.kp, ki=g.ki, kd=g.kd, tau_f=g.tau_f, kb=g.kb,
                          derivative=cfg.derivative, anti_windup=cfg.anti_windup)}
    if result.hp is not None:
        tables["mpc"] = dict(Hp=result.hp, Hp_real=result.hp_real)
    tables["metadata"] = meta
    header = ("Tuned by jaxmpc.tuning (gradient descent through the closed loop).\n"
              "Load with jaxmpc.tuning.load_gains(path) -> (PIDGains, metadata).")
    path.write_text(dump_toml(tables, header))
    return path


def load_gains(path: str | Path, n_joints: int | None = None):
    """Reads a tuned-gain TOML: (PIDGains of float64 numpy (n,) arrays, dict with
    'metadata' and, when present, 'Hp', 'derivative' and 'anti_windup').

    Raises:
      ValueError: naming the field, when [pid] is missing or a gain is not a
        list of finite non-negative numbers of one length (n_joints if given).
    """
    path = Path(path)
    try:
        tree = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name}: not valid TOML: {e}") from None
    if "pid" not in tree or not isinstance(tree["pid"], dict):
        raise ValueError(f"{path.name}: missing table [pid]")
    modes = {"derivative": pid.DERIVATIVE_MODES, "anti_windup": pid.ANTI_WINDUP_MODES}
    unknown = set(tree["pid"]) - set(pid.PIDGains._fields) - set(modes)
    if unknown:
        raise ValueError(f"{path.name}: pid.{sorted(unknown)[0]}: unknown field; expected "
                         f"{pid.PIDGains._fields + tuple(modes)}")
    extra = {"metadata": tree.get("metadata", {})}
    for key, allowed in modes.items():
        if key in tree["pid"]:
            if tree["pid"][key] not in allowed:
                raise ValueError(f"{path.name}: pid.{key}: got {tree['pid'][key]!r}; expected "
                                 f"one of {allowed}")
            extra[key] = tree["pid"][key]
    values = {}
    for name in pid.PIDGains._fields:
        v = tree["pid"].get(name, 0.0 if name in ("tau_f", "kb") else None)
        if v is None:
            raise ValueError(f"{path.name}: missing field 'pid.{name}'")
        arr = np.atleast_1d(np.asarray(v, np.float64))
        if arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"{path.name}: pid.{name}: got {v!r}; expected finite values >= 0")
        values[name] = arr
    n = max(len(a) for a in values.values()) if n_joints is None else n_joints
    for name, arr in values.items():
        if len(arr) not in (1, n):
            raise ValueError(f"{path.name}: pid.{name}: got {len(arr)} values; expected {n}")
        values[name] = np.broadcast_to(arr, (n,)).copy()
    if "mpc" in tree and "Hp" in tree["mpc"]:
        extra["Hp"] = float(tree["mpc"]["Hp"])
    return pid.PIDGains(**values), extra


# ------------------------------------------------------------------ spec files


class _F(NamedTuple):
    kind: str  # "str", "bool", "int", "number", "list_str", "payload", "table"
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    required: bool = False


_SPEC = {
    "tune": {
        "plant": _F("str", choices=rollout_mod.PLANTS, required=True),
        "task": _F("str", choices=control.TASKS, required=True),
        "controller": _F("str", "pid", choices=rollout_mod.CONTROLLERS),
        "duration": _F("number", lo=0.0, hi=600.0, lo_open=True, required=True),
        "quantize": _F("bool", True),
        "dtype": _F("str", "float32", choices=DTYPES),
        "checkpoint": _F("bool", True),
        "output": _F("str", None),
        "derivative": _F("str", "measurement", choices=pid.DERIVATIVE_MODES),
        "anti_windup": _F("str", "clamp", choices=pid.ANTI_WINDUP_MODES),
    },
    "parameters": {
        "tune": _F("list_str", None, choices=TUNABLE),
        "per_joint": _F("bool", True),
        "initial": _F("str", "starting"),
        "hp": _F("number", None, lo=1.0, hi=1000.0),
    },
    "loss": {
        "sse": _F("number", 1.0, lo=0.0),
        "current": _F("number", 0.0, lo=0.0),
        "du": _F("number", 0.0, lo=0.0),
        "overshoot": _F("number", 0.0, lo=0.0),
        "divergence_penalty": _F("number", None, lo=0.0, lo_open=True),
    },
    "objective": {
        "kind": _F("str", "mean", choices=OBJECTIVES),
        "alpha": _F("number", 0.25, lo=0.0, hi=1.0, lo_open=True),
    },
    "variants": {
        "payload": _F("payload", [0.0]),
        "noise_std": _F("number", 0.0, lo=0.0, hi=1.0),
        "noise_seeds": _F("int", 1, lo=1, hi=10_000),
        "mismatch": _F("number", 0.0, lo=0.0, hi=2.0),
        "seed": _F("int", 0, lo=0, hi=2**31 - 1),
    },
    "holdout": {
        "payload": _F("payload", None),
        "noise_std": _F("number", None, lo=0.0, hi=1.0),
        "noise_seeds": _F("int", None, lo=1, hi=10_000),
        "mismatch": _F("number", None, lo=0.0, hi=2.0),
        "seed": _F("int", None, lo=0, hi=2**31 - 1),
    },
    "optimizer": {
        "name": _F("str", "adam"),
        "learning_rate": _F("number", 0.05, lo=0.0, hi=100.0, lo_open=True),
        "clip_norm": _F("number", 1.0, lo=0.0),
        "steps": _F("int", 100, lo=0, hi=1_000_000),
        "starts": _F("int", 1, lo=1, hi=100_000),
        "spread": _F("number", 0.3, lo=0.0, hi=10.0),
        "seed": _F("int", 0, lo=0, hi=2**31 - 1),
        "options": _F("table", {}),
        "reject_factor": _F("number", 3.0, lo=1.0, lo_open=True),
        "schedule": _F("str", "constant", choices=SCHEDULES),
    },
    "hp_check": {
        "range": _F("list_int2", None),
        "tie_rtol": _F("number", 1e-3, lo=0.0),
    },
    "evaluate": {
        "compare_mpc": _F("bool", False),
        "hp_range": _F("list_int2", [1, 30]),
    },
}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_field(where: str, f: _F, v):
    def bad(expect):
        raise ValueError(f"{where}: got {v!r}; expected {expect}")

    rng = ""
    if f.lo is not None or f.hi is not None:
        lo = "-inf" if f.lo is None else f"{f.lo:g}"
        hi = "inf" if f.hi is None else f"{f.hi:g}"
        rng = f" in {'(' if f.lo_open else '['}{lo}, {hi}]"

    def in_range(x) -> bool:
        if not math.isfinite(x):
            return False
        if f.lo is not None and (x <= f.lo if f.lo_open else x < f.lo):
            return False
        return f.hi is None or x <= f.hi

    if f.kind == "str":
        if not isinstance(v, str):
            bad("a string" + (f" from {f.choices}" if f.choices else ""))
        if f.choices and v not in f.choices:
            bad(f"one of {f.choices}")
    elif f.kind == "bool":
        if not isinstance(v, bool):
            bad("true or false")
    elif f.kind == "int":
        if not isinstance(v, int) or isinstance(v, bool) or not in_range(v):
            bad("an integer" + rng)
    elif f.kind == "number":
        if not _is_number(v) or not in_range(float(v)):
            bad("a number" + rng)
    elif f.kind == "list_str":
        if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
            bad(f"a non-empty list of names from {f.choices}")
        for x in v:
            if x not in f.choices:
                bad(f"names from {f.choices}")
        if len(set(v)) != len(v):
            bad("names without repeats")
    elif f.kind == "list_int2":
        if (not isinstance(v, list) or len(v) != 2 or not all(isinstance(x, int) and not
                                                              isinstance(x, bool) for x in v)
                or not 1 <= v[0] <= v[1] <= 10_000):
            bad("[lo, hi], integers with 1 <= lo <= hi")
    elif f.kind == "table":
        if not isinstance(v, dict):
            bad("a table")
    elif f.kind == "payload":
        if isinstance(v, list):
            if not v or not all(_is_number(x) and 0 <= x <= 1e3 and math.isfinite(x) for x in v):
                bad("a non-empty list of payload masses in [0, 1000] kg")
        elif isinstance(v, dict):
            keys = set(v)
            if keys != {"uniform", "count"}:
                raise ValueError(f"{where}: got keys {sorted(keys)}; expected "
                                 "{{uniform = [lo, hi], count = N}} or a list [kg]")
            u, c = v["uniform"], v["count"]
            if (not isinstance(u, list) or len(u) != 2 or not all(_is_number(x) for x in u)
                    or not 0 <= u[0] <= u[1] <= 1e3):
                raise ValueError(f"{where}.uniform: got {u!r}; expected [lo, hi] with "
                                 "0 <= lo <= hi <= 1000 kg")
            if not isinstance(c, int) or isinstance(c, bool) or not 1 <= c <= 100_000:
                raise ValueError(f"{where}.count: got {c!r}; expected an integer in [1, 100000]")
        else:
            bad("a list of payload masses [kg] or {uniform = [lo, hi], count = N}")
    return v


@dataclass(frozen=True)
class TuneSpec:
    """A validated tuning spec (see `load_spec`): section -> {key: value}."""

    path: Path
    values: dict
    digest: str

    def __getitem__(self, section):
        return self.values[section]


def validate_spec(tree: dict, source: str = "spec") -> dict:
    """Validates a parsed tuning-spec tree completely; returns the values with
    defaults filled. Raises ValueError naming `source: section.key`."""
    if not isinstance(tree, dict):
        raise ValueError(f"{source}: expected a TOML table")
    for section, value in tree.items():
        if section not in _SPEC:
            raise ValueError(f"{source}: unknown section [{section}]; allowed sections: "
                             f"{', '.join(_SPEC)}")
        if not isinstance(value, dict):
            raise ValueError(f"{source}: {section}: expected a table [{section}]")
    out = {}
    for section, fields in _SPEC.items():
        given = tree.get(section, {})
        for key in given:
            if key not in fields:
                raise ValueError(f"{source}: unknown field '{section}.{key}'; allowed fields of "
                                 f"[{section}]: {', '.join(fields)}")
        vals = {}
        for key, f in fields.items():
            where = f"{source}: {section}.{key}"
            if key in given:
                vals[key] = _check_field(where, f, given[key])
            elif f.required:
                raise ValueError(f"{where}: missing (required)")
            else:
                vals[key] = f.default
        out[section] = vals

    where = lambda k: f"{source}: {k}"  # noqa: E731
    t, p = out["tune"], out["parameters"]
    names = p["tune"]
    if names is None:
        names = ["hp"] if t["controller"] == "mpc" else (
            ["kp", "ki", "kd"] if t["task"] == "position" else ["kp", "ki"])
        p["tune"] = names
    if t["controller"] == "mpc" and names != ["hp"]:
        raise ValueError(f"{where('parameters.tune')}: got {names!r}; controller 'mpc' tunes "
                         "only ['hp']")
    if t["controller"] == "pid" and "hp" in names:
        raise ValueError(f"{where('parameters.tune')}: 'hp' needs tune.controller = 'mpc'")
    if p["hp"] is not None and t["controller"] != "mpc":
        raise ValueError(f"{where('parameters.hp')}: needs tune.controller = 'mpc'")
    if p["initial"] != "starting":
        init = Path(p["initial"])
        if not init.suffix == ".toml":
            raise ValueError(f"{where('parameters.initial')}: got {p['initial']!r}; expected "
                             "'starting' or a path to a tuned-gain .toml file")
    n_steps = int(round(t["duration"] / 2e-3))
    if n_steps < 2:
        raise ValueError(f"{where('tune.duration')}: got {t['duration']!r}; expected at least "
                         "two control periods (4e-3 s)")
    opt = out["optimizer"]
    _optax_constructor(opt["name"], field=f"{source}: optimizer.name")
    try:
        ctor = getattr(optax, opt["name"])
        params = inspect.signature(ctor).parameters
        for k in opt["options"]:
            if k not in params or k == "learning_rate":
                raise ValueError(f"{where('optimizer.options.' + k)}: unknown option of "
                                 f"optax.{opt['name']}")
            if not (_is_number(opt["options"][k]) or isinstance(opt["options"][k], bool)):
                raise ValueError(f"{where('optimizer.options.' + k)}: got "
                                 f"{opt['options'][k]!r}; expected a number or a boolean")
    except (TypeError,) as e:  # pragma: no cover
        raise ValueError(f"{where('optimizer.options')}: {e}") from None
    h = out["hp_check"]
    if t["controller"] != "mpc" and "hp_check" in tree:
        raise ValueError(f"{where('hp_check')}: needs tune.controller = 'mpc'")
    hp_max = LoopConfig().hp_max
    if h["range"] is None:
        h["range"] = [1, hp_max]
    if h["range"][1] > hp_max:
        raise ValueError(f"{where('hp_check.range')}: got {h['range']!r}; hi must be <= "
                         f"LoopConfig.hp_max = {hp_max}")
    e = out["evaluate"]
    if e["compare_mpc"] and t["controller"] != "pid":
        raise ValueError(f"{where('evaluate.compare_mpc')}: needs tune.controller = 'pid'")
    if e["hp_range"][1] > hp_max:
        raise ValueError(f"{where('evaluate.hp_range')}: got {e['hp_range']!r}; hi must be <= "
                         f"{hp_max}")
    hold = out["holdout"]
    for key in hold:
        if hold[key] is None:
            hold[key] = out["variants"][key] if key != "seed" else out["variants"]["seed"] + 1
    return out


def load_spec(path: str | Path) -> TuneSpec:
    """Reads and validates a tuning spec TOML (before anything is compiled).

    Raises:
      ValueError: naming the field, for an unknown section or key, a wrong
        type, a value out of range or an inconsistent combination.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read the spec: {e}") from None
    try:
        tree = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name}: not valid TOML: {e}") from None
    values = validate_spec(tree, path.name)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    spec = TuneSpec(path, values, digest)
    cfg = _spec_cfg(spec)  # LoopConfig's own checks, before anything is compiled
    init = values["parameters"]["initial"]
    if init != "starting":
        init_path = Path(init) if Path(init).is_absolute() else path.parent / init
        if not init_path.exists():
            raise ValueError(f"{path.name}: parameters.initial: no such file: {init_path}")
        try:
            load_gains(init_path, cfg.n_joints)
        except ValueError as e:
            raise ValueError(f"{path.name}: parameters.initial: {e}") from None
    return spec


def _payloads(v: dict) -> list[float]:
    pay = v["payload"]
    if isinstance(pay, list):
        return [float(x) for x in pay]
    lo, hi = pay["uniform"]
    u = np.asarray(jax.random.uniform(jax.random.fold_in(jax.random.PRNGKey(v["seed"]), 7),
                                      (pay["count"],), jnp.float32), np.float64)
    return [float(x) for x in lo + (hi - lo) * u]


def _spec_cfg(spec: TuneSpec) -> LoopConfig:
    t = spec["tune"]
    return LoopConfig(plant=t["plant"], task=t["task"], controller=t["controller"],
                      duration=float(t["duration"]), quantize=t["quantize"],
                      derivative=t["derivative"], anti_windup=t["anti_windup"])


def _variants_of(cfg, section, base):
    return make_variants(cfg, payloads=_payloads(section), noise_std=float(section["noise_std"]),
                         noise_seeds=int(section["noise_seeds"]),
                         mismatch=float(section["mismatch"]), seed=int(section["seed"]), base=base)


def _plot_history(path: Path, result: TuneResult, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    h = result.history
    steps = np.arange(h.shape[0])
    for s in range(h.shape[1]):
        ax.plot(steps, h[:, s], lw=0.8, alpha=0.5, color="tab:gray" if s != result.start else
                "tab:blue", label=None)
    ax.plot(steps, np.minimum.accumulate(np.min(h, axis=1)), color="tab:red", lw=1.8,
            label="best so far (all starts)")
    ax.axhline(result.initial_loss, color="k", ls=":", lw=1, label="starting gains")
    if np.all(h > 0):
        ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("objective")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _write_table(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def format_table(rows: list[dict], columns: Sequence[str] | None = None) -> str:
    """A plain-text table of dict rows."""
    columns = list(columns or rows[0])

    def fmt(v):
        if isinstance(v, (float, np.floating)):
            return f"{float(v):.5g}"
        return str(v)

    cells = [[fmt(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = lambda vals: "  ".join(v.rjust(w) for v, w in zip(vals, widths))  # noqa: E731
    return "\n".join([line(columns), line(["-" * w for w in widths])] + [line(r) for r in cells])


def run_tune_spec(spec_path: str | Path, out_dir: str | Path, force: bool = False,
                  verbose: bool = True, install: bool = False) -> dict:
    """Runs a tuning spec end to end: validate, build the variants, tune, write
    the gains TOML, the loss curve PNG and the held-out results table.

    Outputs in out_dir: tuned_gains.toml (a copy), loss_curve.png, heldout.csv,
    summary.json. The spec's `tune.output` (relative to the spec file's folder,
    usually a shipped file in sweeps/paper/) receives the gains TOML only with
    `install=True` (`jaxmpc tune SPEC --install`); shipped files are never
    replaced silently. When out_dir already holds a summary of the
    same spec (same text), it is returned without running (summary["cached"]);
    a summary of another spec raises FileExistsError unless `force`.

    Returns:
      the summary dict (paths, losses, gains, held-out table rows, timings).
    """
    spec = load_spec(spec_path)
    out_dir = Path(out_dir)
    summary_path = out_dir / "summary.json"
    if summary_path.exists() and not force:
        old = json.loads(summary_path.read_text())
        if old.get("spec_digest") == spec.digest:
            old["cached"] = True
            return old
        raise FileExistsError(f"{out_dir}: holds the results of another spec "
                              f"({old.get('spec')}); use force=True (--force) to overwrite")
    t = spec["tune"]
    if t["dtype"] == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(t["dtype"])
    cfg = _spec_cfg(spec)
    p, o = spec["parameters"], spec["optimizer"]
    base = cast(rollout_mod.default_scenario(cfg, Hp=p["hp"]), dtype)
    gains = None
    if p["initial"] != "starting":
        init_path = Path(p["initial"])
        if not init_path.is_absolute():
            init_path = spec.path.parent / init_path
        gains, _ = load_gains(init_path, cfg.n_joints)
        base = base._replace(pid=cast(pid.PIDGains(*(jnp.asarray(g) for g in gains)), dtype))
    train, train_rows = _variants_of(cfg, spec["variants"], base)
    hold, hold_rows = _variants_of(cfg, spec["holdout"], base)
    loss = LossWeights(**{k: (None if v is None else float(v)) for k, v in spec["loss"].items()})
    objective = Objective(spec["objective"]["kind"], float(spec["objective"]["alpha"]))
    h = spec["hp_check"]

    best_so_far = [np.inf]

    def progress(it, values):
        # The best evaluated objective so far (over steps and starts): never increases.
        best_so_far[0] = min(best_so_far[0], float(np.min(values)))
        if verbose and (it % max(1, o["steps"] // 10) == 0 or it == o["steps"]):
            print(f"  step {it:5d}  best objective {best_so_far[0]:.6g}", flush=True)

    if verbose:
        print(f"tuning {cfg.plant}/{cfg.task}/{cfg.controller} on {len(train_rows)} variants, "
              f"{o['starts']} starts x {o['steps']} steps ({o['name']}, lr {o['learning_rate']})",
              flush=True)
    t0 = time.perf_counter()
    result = tune(cfg, train, tunable=p["tune"], per_joint=p["per_joint"], loss=loss,
                  objective=objective, optimizer=o["name"], learning_rate=float(o["learning_rate"]),
                  clip_norm=float(o["clip_norm"]) or None, optimizer_options=o["options"],
                  reject_factor=float(o["reject_factor"]), schedule=o["schedule"],
                  steps=o["steps"], starts=o["starts"], spread=float(o["spread"]), seed=o["seed"],
                  checkpoint=t["checkpoint"], hp_check=tuple(h["range"]),
                  hp_tie_rtol=float(h["tie_rtol"]), callback=progress)
    tune_time = time.perf_counter() - t0

    # Held-out evaluation: the starting and the tuned controller on train + held-out variants.
    both = concat_batches(train, hold)
    n_train = len(train_rows)
    start_gains = base.pid
    before = evaluate(cfg, both, gains=start_gains, loss=loss)
    after = evaluate(cfg, both, gains=result.gains, hp=result.hp, loss=loss)
    mpc_eval = None
    e = spec["evaluate"]
    if e["compare_mpc"]:
        # One vmapped grid over (H_p, variant): the best H_p by the objective on
        # the tuning variants, then its metrics on every variant.
        mcfg = cfg.replace(controller="mpc")
        hps = np.arange(e["hp_range"][0], e["hp_range"][1] + 1, dtype=np.float64)
        grid = evaluate_hp_grid(mcfg, both, hps, loss=loss)
        sweep = np.asarray(jax.vmap(lambda l: aggregate(l, objective))(
            jnp.asarray(grid["loss"][:, :n_train])))
        ib = int(np.argmin(sweep))
        best_hp = float(hps[ib])
        mpc_eval = {k: v[ib] for k, v in grid.items()}
    rows = []
    for i, r in enumerate(train_rows + hold_rows):
        row = dict(set="tune" if i < n_train else "holdout", payload=r["payload"],
                   noise_seed=r["noise_seed"], torque_factor=r["torque_factor"],
                   loss_start=float(before["loss"][i]), loss_tuned=float(after["loss"][i]),
                   rms_error_start=float(before["rms_error"][i]),
                   rms_error_tuned=float(after["rms_error"][i]),
                   max_error_tuned=float(after["max_error"][i]),
                   rms_current_tuned=float(after["rms_current"][i]),
                   diverged_tuned=bool(after["diverged"][i]))
        if mpc_eval is not None:
            row.update(loss_mpc=float(mpc_eval["loss"][i]),
                       rms_error_mpc=float(mpc_eval["rms_error"][i]), mpc_hp=best_hp,
                       diverged_mpc=bool(mpc_eval["diverged"][i]))
        rows.append(row)

    out_dir.mkdir(parents=True, exist_ok=True)
    meta = dict(spec=str(spec.path), spec_digest=spec.digest,
                holdout_loss_start=float(np.mean(before["loss"][n_train:])),
                holdout_loss_tuned=float(np.mean(after["loss"][n_train:])))
    gains_copy = write_gains(out_dir / "tuned_gains.toml", result, meta)
    output = None
    if t["output"] and install:
        output = Path(t["output"])
        if not output.is_absolute():
            output = spec.path.parent / output
        write_gains(output, result, meta)
    _plot_history(out_dir / "loss_curve.png", result,
                  f"{spec.path.name}: {cfg.plant} {cfg.task} {cfg.controller}, "
                  f"{o['name']} lr {o['learning_rate']}, {o['starts']} starts")
    _write_table(out_dir / "heldout.csv", rows)
    held = [r for r in rows if r["set"] == "holdout"]
    summary = dict(
        spec=str(spec.path), spec_digest=spec.digest, cached=False,
        plant=cfg.plant, task=cfg.task, controller=cfg.controller,
        gains_path=str(output) if output else str(gains_copy), gains_copy=str(gains_copy),
        loss_curve=str(out_dir / "loss_curve.png"), table=str(out_dir / "heldout.csv"),
        initial_loss=result.initial_loss, final_loss=result.loss,
        final_losses=result.final_losses.tolist(), best_start=result.start,
        skipped_steps=result.skipped_steps.tolist(),
        rejected_steps=result.rejected_steps.tolist(), dropped_gradients=result.dropped_gradients,
        diverged_evaluations=result.diverged_evaluations,
        gains={k: np.asarray(v).tolist() for k, v in result.gains._asdict().items()},
        hp=result.hp, hp_real=result.hp_real,
        hp_check=None if result.hp_check is None else {
            k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
            for k, v in result.hp_check.items()},
        holdout_loss_start=meta["holdout_loss_start"], holdout_loss_tuned=meta["holdout_loss_tuned"],
        holdout_loss_mpc=None if mpc_eval is None else float(np.mean(mpc_eval["loss"][n_train:])),
        mpc_best_hp=None if mpc_eval is None else best_hp,
        checkpoint=t["checkpoint"] and "checkpoint" in {f.name for f in dataclasses.fields(LoopConfig)},
        compile_s=result.compile_time, tune_s=tune_time, rows=rows)
    summary_path.write_text(json.dumps(summary, indent=1))
    if verbose:
        cols = ["set", "payload", "noise_seed", "loss_start", "loss_tuned", "rms_error_tuned",
                "diverged_tuned"] + (["loss_mpc", "rms_error_mpc"] if mpc_eval else [])
        print(format_table(held or rows, cols))
        print(f"objective {result.initial_loss:.6g} -> {result.loss:.6g}; held-out mean loss "
              f"{meta['holdout_loss_start']:.6g} -> {meta['holdout_loss_tuned']:.6g}"
              + (f" (MPC at H_p={best_hp:g}: {summary['holdout_loss_mpc']:.6g})" if mpc_eval
                 else ""))
        print(f"gains written to {summary['gains_path']}")
    return summary


# ------------------------------------------------------------------ CLI helpers


def add_tune_arguments(parser) -> None:
    """Adds the arguments of `jaxmpc tune SPEC.toml` to an argparse parser."""
    parser.add_argument("spec", help="tuning spec TOML (see sweeps/tune_*.toml)")
    parser.add_argument("--out", "-o", default=None,
                        help="output folder (default: runs/tune/<spec name>)")
    parser.add_argument("--force", action="store_true",
                        help="overwrite an output folder that holds another spec's results, "
                             "or rerun the same spec")
    parser.add_argument("--quiet", "-q", action="store_true", help="print only the summary line")
    parser.add_argument("--install", action="store_true",
                        help="also replace the spec's tune.output (a shipped file in "
                             "sweeps/paper/); without it only the output folder is written")


def main_tune(args) -> int:
    """Runs `jaxmpc tune` from parsed arguments; returns the exit status."""
    out = args.out or str(Path("runs") / "tune" / Path(args.spec).stem)
    from jaxmpc import search_run

    if search_run.has_search(args.spec):
        # A spec with [search]: Sobol screening of every static group, then refinement.
        try:
            search_run.run_search_spec(args.spec, out, install=getattr(args, "install", False),
                                       force=args.force, verbose=not args.quiet)
        except (ValueError, FileExistsError, RuntimeError) as e:
            print(f"jaxmpc tune: error: {e}")
            return 2
        return 0
    try:
        summary = run_tune_spec(args.spec, out, force=args.force, verbose=not args.quiet,
                                install=getattr(args, "install", False))
    except (ValueError, FileExistsError) as e:
        print(f"jaxmpc tune: error: {e}")
        return 2
    if summary.get("cached"):
        print(f"{out}: already holds this spec's results (use --force to rerun)")
    if args.quiet or summary.get("cached"):
        print(f"objective {summary['initial_loss']:.6g} -> {summary['final_loss']:.6g}; "
              f"gains in {summary['gains_path']}")
    return 0


__all__ = [
    "GAIN_NAMES",
    "LossWeights",
    "Objective",
    "OptimizerSpec",
    "TuneResult",
    "TuneSpec",
    "add_tune_arguments",
    "aggregate",
    "as_batch",
    "cast",
    "concat_batches",
    "evaluate",
    "evaluate_hp_grid",
    "format_table",
    "hp_sweep",
    "initial_parameters",
    "load_gains",
    "load_spec",
    "main_tune",
    "make_variants",
    "memory_report",
    "objective_and_grad",
    "objective_value",
    "parameters_to_controls",
    "run_tune_spec",
    "tune",
    "validate_spec",
    "variant_loss",
    "with_checkpoint",
    "write_gains",
]
