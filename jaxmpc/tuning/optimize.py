"""The multi-start optimiser: optax steps through the closed loop, with the
divergence guard, and `tune`, the public entry point."""

from __future__ import annotations

import functools
import time
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxmpc import pid
from jaxmpc.core.cache import exported
from jaxmpc.core.pytree import all_finite, cast
from jaxmpc.rollout import LoopConfig, Scenario
from jaxmpc.tuning.evaluate import as_batch, best_unflagged, hp_sweep
from jaxmpc.tuning.objective import initial_parameters, objective_and_grad, parameters_to_controls
from jaxmpc.tuning.settings import (DTYPES, SCHEDULES, TUNABLE, Layout, LossWeights, Objective,
                                    OptimizerSpec, Setup)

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
def _init_states(setup: Setup, thetas, learning_rate) -> TrainState:
    starts = jax.tree_util.tree_leaves(thetas)[0].shape[0]
    dtype = jax.tree_util.tree_leaves(thetas)[0].dtype
    tx = setup.optimizer.build(jnp.asarray(learning_rate, dtype))
    return TrainState(thetas, jax.vmap(tx.init)(thetas), thetas,
                      jnp.full(starts, jnp.inf, dtype), jnp.full(starts, jnp.iinfo(jnp.int32).max,
                                                                 jnp.int32),
                      jnp.ones(starts, dtype))


def _violates(setup: Setup, theta, batch, base_gains, base_hp, aux) -> jax.Array:
    """() bool: theta breaks setup.constraints on some variant (tension floor,
    divergence, and when `check_rho` the spectral radius at the hold)."""
    from jaxmpc.tuning import constraints as constraints_mod
    from jaxmpc.tuning.objective import with_controls

    c = setup.constraints
    bad = jnp.min(aux["min_tension"]) < c.tuning_tension_floor
    if not c.allow_divergence:
        bad = bad | jnp.any(aux["diverged"])
    if c.check_rho:
        gains, hp = parameters_to_controls(jax.lax.stop_gradient(theta), setup.layout,
                                           base_gains, base_hp)
        rho = jax.vmap(lambda sc: constraints_mod.rho_of(
            setup.cfg.replace(checkpoint=False), with_controls(sc, gains, hp)))(batch)
        bad = bad | ~(jnp.max(rho) <= c.rho_max)
    return bad


@functools.partial(jax.jit, static_argnames=("setup",))
def _step(setup: Setup, state: TrainState, batch, base_gains, base_hp):
    """Evaluates every start at its current theta, then takes one step.

    Per start: a point with more diverged variants than the best point, or an
    objective above `reject_factor` x best, or (with `setup.constraints`) a point
    that breaks a constraint, is rejected: the start returns to its best point
    and its step scale halves (its optax state is kept). A start with no
    feasible point yet keeps stepping from an infeasible one, recording no best
    (its best stays inf until it finds a feasible point). Otherwise
    the optimiser's update (`OptimizerSpec.build`: clipping, the optimiser, the
    schedule, all inside `optax.apply_if_finite`, which skips a non-finite
    gradient) times the scale is applied.
    """
    tx = setup.optimizer.build()
    factor = setup.optimizer.reject_factor

    def one(st: TrainState):
        theta = st.theta
        value, grad, aux = objective_and_grad(setup, theta, batch, base_gains, base_hp)
        n_div = jnp.sum(aux["diverged"]).astype(jnp.int32)
        finite = all_finite(grad) & jnp.isfinite(value)
        infeasible = jnp.zeros((), bool)
        if setup.constraints is not None:
            infeasible = _violates(setup, theta, batch, base_gains, base_hp, aux)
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
                    grad_norm=jnp.where(finite, optax.tree.norm(grad), 0.0))
        updates, opt_state = tx.update(grad, st.opt_state, theta)
        stepped = optax.apply_updates(theta, jax.tree_util.tree_map(
            lambda u: (st.scale * u).astype(u.dtype), updates))
        new_theta = pick(reject, st.best_theta, stepped)
        new_opt = pick(reject, st.opt_state, opt_state)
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
    setup: Setup
    seed: int
    learning_rate: float
    infeasible_steps: np.ndarray | None = None
    """(starts,) steps rejected because the point broke setup.constraints."""






def resolve_dtype(dtype):
    if dtype is None:
        return None
    name = jnp.dtype(dtype).name
    if name not in DTYPES:
        raise ValueError(f"dtype: got {dtype!r}; expected one of {DTYPES}")
    if name == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("dtype: 'float64' needs jax_enable_x64 (call "
                         "jax.config.update('jax_enable_x64', True) before building anything)")
    return jnp.dtype(name)




def check_tunable(cfg: LoopConfig, names: Sequence[str]) -> tuple[str, ...]:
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
    callback: Callable[[int, np.ndarray, float], None] | None = None,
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
      callback: called each step as callback(step, objective values (starts,), best
        objective so far (never increases)).
      start_gains, start_hps: explicit starting points (multi-start from the
        best points of a screening, `jaxmpc.tuning.search`): one start per
        entry (equal lengths when both are given); `starts` and `spread` are
        then ignored, and start 0 is the first entry.
      constraints: a `jaxmpc.tuning.constraints.Constraints`: a step landing on
        a point that breaks it is rejected like a diverging one (see `_step`).
    Returns:
      TuneResult. Reproducible: the same inputs and seed give the same result.
    """
    dtype = resolve_dtype(dtype)
    batch = as_batch(scenario_or_batch)
    batch = batch if dtype is None else cast(batch, dtype)
    if cfg.traces:
        cfg = cfg.replace(traces=False)
    cfg = cfg.replace(checkpoint=checkpoint)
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
    names = check_tunable(cfg, tunable)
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
                        float(reject_factor), schedule, steps)
    opt.build(learning_rate)  # fails now on bad names or options
    layout = Layout(names, bool(per_joint), cfg.n_joints)
    setup = Setup(cfg, layout, loss, objective, opt, constraints)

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
    # Traced once over runs, like a sweep's programs (`cache.exported`, keyed on the Setup).
    step = exported(jax.jit(functools.partial(_step, setup)),
                    (state, batch, base_gains, base_hp), repr(("tune step", setup)))
    for it in range(steps + 1):
        # The last call only evaluates (its update is discarded): one compiled kernel.
        state, info = step(state, batch, base_gains, base_hp)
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
            callback(it, values, float(np.min(np.asarray(state.best_value))))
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
            losses_hp, flags_hp = hp_sweep(cfg, batch, values_hp, loss, objective,
                                           return_flags=True)
            # The best integer H_p is never a flagged one (diverged, slack cable,
            # FK not converged) unless every H_p is.
            ib, all_flagged = best_unflagged(losses_hp, flags_hp)
            best_int = float(values_hp[ib])
            if lo <= hp_round <= hi:
                l_round = float(losses_hp[int(hp_round - lo)])
                f_round = bool(flags_hp[int(hp_round - lo)])
            else:
                l_r, f_r = hp_sweep(cfg, batch, np.array([hp_round]), loss, objective,
                                    return_flags=True)
                l_round, f_round = float(l_r[0]), bool(f_r[0])
            agree = (l_round <= losses_hp[ib] + hp_tie_rtol * abs(losses_hp[ib])
                     and (all_flagged or not f_round))
            check = dict(values=values_hp, losses=losses_hp, flagged=flags_hp, best=best_int,
                         best_loss=float(losses_hp[ib]), all_flagged=all_flagged,
                         rounded=hp_round, rounded_loss=l_round, rounded_flagged=f_round,
                         agree=bool(agree))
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
