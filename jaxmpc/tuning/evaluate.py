"""Evaluating gains over a batch of variants: per-variant metrics, the H_p sweep and
grid, and the tuning variants themselves (built with `jaxmpc.variants`)."""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc import pid, variants
from jaxmpc import rollout as rollout_mod
from jaxmpc.rollout import LoopConfig, Scenario
from jaxmpc.tuning.objective import aggregate, variant_loss
from jaxmpc.tuning.settings import LossWeights, Objective

# ------------------------------------------------------------------ evaluation


def is_batched(sc: Scenario) -> bool:
    key = jnp.asarray(sc.key)
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key.ndim == 1
    return key.ndim == 2


def as_batch(scenario: Scenario) -> Scenario:
    """A batched Scenario (leading axis on every leaf): unchanged if already batched."""
    if is_batched(scenario):
        return scenario
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], scenario)


def flagged(cfg: LoopConfig, m: rollout_mod.Metrics) -> jax.Array:
    """True where a run carries a flag of `jaxmpc.sweep`'s status column:
    diverged, slack_cable (min tension < 0) or fk_not_converged (FK residual
    above cfg.fk_tolerance). A flagged run never wins a ranking."""
    return m.diverged | (m.min_tension < 0) | (m.max_fk_residual > cfg.fk_tolerance)


@functools.partial(jax.jit, static_argnames=("cfg", "weights", "objective"))
def _hp_sweep(cfg, weights, objective, batch, hps):
    def at(hp):
        losses, _, m = jax.vmap(lambda sc: variant_loss(
            cfg, sc._replace(mpc=sc.mpc._replace(Hp=hp.astype(sc.mpc.Hp.dtype))), weights))(batch)
        return aggregate(losses, objective), jnp.any(flagged(cfg, m))

    return jax.vmap(at)(hps)


def hp_sweep(cfg: LoopConfig, batch: Scenario, hp_values, loss: LossWeights = LossWeights(),
             objective: Objective = Objective(), *, return_flags: bool = False):
    """The objective at each horizon of hp_values (K,) over the batch, under vmap
    (the exhaustive integer sweep that checks a tuned real H_p). Returns (K,);
    with return_flags, also (K,) bool: some variant is `flagged` at that H_p."""
    if cfg.controller != "mpc":
        raise ValueError("controller: the H_p sweep needs controller 'mpc'")
    cfg = cfg.replace(traces=False, checkpoint=False)
    batch = as_batch(batch)
    hps = jnp.asarray(hp_values, batch.mpc.Hp.dtype)
    values, flags = _hp_sweep(cfg, loss, objective, batch, hps)
    values = np.asarray(values, np.float64)
    return (values, np.asarray(flags, bool)) if return_flags else values


def best_unflagged(values, flags) -> tuple[int, bool]:
    """(index of the smallest value among the unflagged entries, all_flagged).
    When every entry is flagged, the smallest of all, with all_flagged True."""
    values, flags = np.asarray(values, np.float64), np.asarray(flags, bool)
    if flags.all():
        return int(np.argmin(values)), True
    return int(np.argmin(np.where(flags, np.inf, values))), False


def best_horizon(hps, grid: dict, n_train: int, objective: Objective = Objective()):
    """The best H_p of an `evaluate_hp_grid` result, as `run_tune_spec` picks it:
    the objective over the tuning variants (the first n_train columns), among
    the horizons where no tuning variant is flagged. Returns (H_p, index,
    all_flagged)."""
    scores = np.asarray(jax.vmap(lambda losses: aggregate(losses, objective))(
        jnp.asarray(grid["loss"][:, :n_train])))
    flags = np.any(np.asarray(grid["flagged"])[:, :n_train], axis=1)
    ib, all_flagged = best_unflagged(scores, flags)
    return float(np.asarray(hps)[ib]), ib, all_flagged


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
                    settling_time=m.settling_time, diverged=div, min_tension=m.min_tension,
                    max_fk_residual=m.max_fk_residual, flagged=flagged(cfg, m))

    return jax.vmap(one)(batch)


def evaluate(cfg: LoopConfig, batch: Scenario, *, gains: pid.PIDGains | None = None,
             hp=None, loss: LossWeights = LossWeights()) -> dict[str, np.ndarray]:
    """Per-variant metrics (N,) of a batch, optionally with other gains / horizon.

    Returns dict of numpy arrays: loss, sse, rms_error (mean over joints),
    max_error, rms_current (mean), rms_du (mean), overshoot (max), settling_time,
    diverged, min_tension, max_fk_residual, flagged (see `flagged`).
    """
    cfg = cfg.replace(traces=False, checkpoint=False)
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
    cfg = cfg.replace(traces=False, checkpoint=False)
    batch = as_batch(batch)
    hps = jnp.asarray(hp_values, batch.mpc.Hp.dtype)
    out = _evaluate_grid(cfg, loss, batch, hps)
    return {k: np.asarray(v) for k, v in out.items()}


# ------------------------------------------------------------------ variants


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
    """A batch of plant variants (leading axis on every leaf) and its table, in the
    vocabulary of `jaxmpc.variants` (a convenience over `variants_from_spec`).

    One variant per (payload, noise seed): the truth carries `payload.mass` [kg]
    while the controller's model stays nominal; with mismatch = s > 0 the truth's
    `mismatch_fields` of the plant get independent lognormal factors exp(s N(0, 1));
    the encoder noise std [rad] is noise_std. Everything random is drawn from seed.
    """
    grid = {"payload.mass": tuple(float(p) for p in payloads)}
    random = {f"plant.{f}": variants.Distribution("lognormal", 0.0, float(mismatch))
              for f in MISMATCH_FIELDS[cfg.plant]} if mismatch > 0 else {}
    if noise_std > 0:
        grid["sensor.noise_std"] = (float(noise_std),)
    spec = variants.VariantSpec(cfg.plant, grid, random, int(noise_seeds), int(seed))
    return variants_from_spec(cfg, spec, base)


MISMATCH_FIELDS = {
    "pendulum": ("inertia_pivot", "viscous_friction", "torque_constant", "coulomb_friction"),
    "cable_robot": ("pulley_inertia", "viscous_friction", "torque_constant", "inertia"),
}
"""The truth's fields that `make_variants(mismatch=...)` scales."""


def variants_from_spec(cfg: LoopConfig, spec: variants.VariantSpec, base: Scenario | None = None
                       ) -> tuple[Scenario, list[dict]]:
    """(batched Scenario, one dict of axis values per variant) of a variant set."""
    base = rollout_mod.default_scenario(cfg, seed=spec.seed) if base is None else base
    variants.check_sensor_noise(spec, cfg.sensor_noise, base)
    batch, table = variants.scenario_batch(spec, base)
    names = [a for a in table if a != "variant"]
    rows = [{"variant": int(table["variant"][i]), **{a: _plain(table[a][i]) for a in names}}
            for i in range(spec.n_variants)]
    return batch, rows


def _plain(x):
    return x.item() if hasattr(x, "item") else x
